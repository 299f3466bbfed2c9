"""`sphflow serve` as a process tree: a supervisor, the API process, the workers.

The supervisor binds the listening socket, runs the backend (local workers or the Dask
dispatcher, the reaper: :class:`api.lifecycle.Backend`) and starts the API process
(uvicorn serving ``api.app:app`` on the inherited socket, with no backend of its own).
When the API process dies, of a crash or a kill, the supervisor starts another on the
same socket (connections wait in its backlog meanwhile); the workers are the
supervisor's children, so they and their runs go on untouched. SIGTERM or SIGINT stop
the API process, then the workers (their runs go back to the queue).
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from api.lifecycle import Backend
from api.settings import Settings
from api.store import RunStore

log = logging.getLogger("sphflow.api")


def _die_with_parent() -> None:
    # Linux: the API process gets SIGTERM when the supervisor dies, even of a SIGKILL,
    # so no orphan keeps serving the socket
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _api_process(settings: Settings, sock: socket.socket, restarts: int) -> subprocess.Popen:
    env = {**os.environ, **settings.to_env(), "SPHFLOW_API_ONLY": "1", "SPHFLOW_API_RESTARTS": str(restarts)}
    return subprocess.Popen([sys.executable, "-m", "uvicorn", "api.app:app", "--fd", str(sock.fileno()),
                             "--log-level", "warning", "--timeout-graceful-shutdown", "10"],
                            env=env, pass_fds=(sock.fileno(),), preexec_fn=_die_with_parent)


def serve(settings: Settings, host: str, port: int, *, restart_delay_s: float = 0.5) -> int:
    """Run the service until SIGTERM or SIGINT; returns the number of API restarts."""
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(2048)
    store = RunStore(settings.runs_dir)
    backend = Backend(settings, store).start()
    restarts = 0
    api = _api_process(settings, sock, restarts)
    try:
        while not stop.wait(0.2):
            code = api.poll()
            if code is None:
                continue
            restarts += 1
            log.error("the API process %s exited with %s; starting another (restart %d)", api.pid, code, restarts)
            print(f"sphflow: the API process {api.pid} exited with {code}; restarting it (restart {restarts})",
                  file=sys.stderr, flush=True)
            time.sleep(restart_delay_s)  # a process that dies at once is not restarted in a busy loop
            api = _api_process(settings, sock, restarts)
    finally:
        if api.poll() is None:
            api.terminate()
            try:
                api.wait(20)
            except subprocess.TimeoutExpired:
                api.kill()
                api.wait()
        backend.stop()
        sock.close()
    return restarts
