"""Worker processes: take run ids from the queue, run them, record progress and outcome.

A worker is a plain process (``sphflow worker``, or started by ``sphflow serve``) that first
warms up (loads, or on a cold cache compiles, the engine for the paths ``Settings.warmup``
names: :func:`sphflow.warmup.warm_up`), its state in the store's ``workers`` table for the
service's status, then loops: claim the oldest queued run, run it with a progress callback that writes the
heartbeat and progress to the database about once a second and stops the run when a
cancel was requested or its wall-time cap is passed, then record the outcome. SIGTERM
or SIGINT stop it gracefully: a run in progress is put back at the head of the queue
(its partial file removed) so the next worker start runs it again.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

from api.progress import ProgressPace
from api.settings import Settings
from api.store import READY, WARMING, RunStore, worker_name
from sphflow.run_status import CANCELLED, FAILED, QUEUED, SUCCEEDED


class _Stop(Exception):
    """The worker was asked to shut down while running a run."""


class _Watch:
    """The progress callback of one run: heartbeat, cancel and wall-time checks."""

    def __init__(self, store: RunStore, record: dict, settings: Settings, stopping):
        self.store, self.run_id, self.stopping = store, record["id"], stopping
        self.pace = ProgressPace(min(record["max_wall_time_s"], settings.max_wall_time_s), settings.heartbeat_s)

    def starting(self, expected_s: float | None) -> None:
        """The runner's word before anything compiles (:class:`sphflow.warmup.CompileWatch`): the run's
        page says "compiling" only when this worker compiles its path (expected_s not None)."""
        if expected_s is not None:
            self.store.note_compiling(self.run_id, expected_s if expected_s == expected_s else 0.0)

    def __call__(self, p):
        import sphflow

        if self.stopping():
            raise _Stop()
        record = self.pace.record(p)
        if record is not None and self.store.progress(self.run_id, **record):
            raise sphflow.RunCancelled("cancelled on request while running")


def run_spec(spec_json: str, path, watch) -> tuple[str, str]:
    """Run a spec into ``path``; the outcome as (status, reason). Shared with the Dask task."""
    import sphflow
    from sphflow.runner import run_to_file

    try:
        run_to_file(spec_json, path, watch)
    except _Stop:
        raise
    except sphflow.RunCancelled as exc:
        return CANCELLED, str(exc)
    except sphflow.SimulationError as exc:
        return FAILED, exc.reason
    except Exception as exc:  # noqa: BLE001 - any failure of a run is recorded, the worker goes on
        return FAILED, f"{type(exc).__name__}: {exc}"
    return SUCCEEDED, ""


def _beat(store: RunStore, run_id: str, interval: float, done: threading.Event) -> None:
    while not done.wait(interval):
        store.touch(run_id)


def run_counters(path) -> dict:
    """Steps, frames and simulated time of a written run, from its attributes only (never its frames)."""
    from sphflow.trajectory import run_outcome

    out = run_outcome(path)
    return {"steps": int(out["attrs"]["steps"]), "frames": out["frames"], "sim_time": out["time"]}


def file_counters(path, timeout: float | None = None) -> dict:
    """Frames, simulated time and steps of the last frame in a trajectory (of a run that may have
    ended without its writer's last word); only the per-frame scalars are read."""
    import netCDF4

    from sphflow.trajectory import file_lock

    with file_lock(path, exclusive=False, timeout=timeout), netCDF4.Dataset(path, "r") as nc:
        frames = len(nc.dimensions["time"])
        last = (float(nc["time"][frames - 1]), int(nc["step"][frames - 1])) if frames else (0.0, 0)
    return {"frames": frames, "sim_time": last[0], "steps": last[1]}


def settle(store: RunStore, run_id: str, timeout: float | None = None) -> None:
    """Make the file of an ended run say what its record says: status, reason and frame counters."""
    from sphflow.trajectory import mark_outcome

    record, path = store.get(run_id), store.trajectory(run_id)
    if record is None or not path.is_file():
        return
    mark_outcome(path, record["status"], record["failure_reason"], timeout=timeout)
    store.settle(run_id, **file_counters(path, timeout))


def execute(store: RunStore, record: dict, settings: Settings, stopping=lambda: False) -> str:
    """Run one claimed run to its end; returns its final status."""
    run_id = record["id"]
    path = store.trajectory(run_id)
    watch = _Watch(store, record, settings, stopping)
    # a beat of its own: compiling (tens of seconds on a cold cache) calls no progress callback
    done = threading.Event()
    beat = threading.Thread(target=_beat, args=(store, run_id, settings.heartbeat_s, done), daemon=True)
    beat.start()
    try:
        status, reason = run_spec(record["spec"], path, watch)
    except _Stop:
        status = store.requeue(run_id, settings.max_attempts)
        if status == QUEUED:
            path.unlink(missing_ok=True)  # it starts again from the beginning
        elif status == FAILED and path.is_file():  # out of attempts: the file says why, as the record does
            from sphflow.trajectory import mark_outcome

            mark_outcome(path, FAILED, store.get(run_id)["failure_reason"])
        return status
    finally:
        done.set()
        beat.join()
    counters = {"wall_time": watch.pace.elapsed()}
    if path.exists():
        try:
            counters.update(run_counters(path))
        except Exception:  # noqa: BLE001 - a broken file must not lose the outcome
            pass
    store.finish(run_id, status, reason=reason, **counters)
    now = store.get(run_id)
    if now is not None and now["status"] != status:
        # the reaper ended it while this worker was stalled: the record's outcome stands, and the
        # file, which this worker has just marked with its own, is made to agree with it
        try:
            settle(store, run_id)
        except Exception as exc:  # noqa: BLE001 - the record keeps the outcome
            print(f"sphflow worker: could not settle the file of run {run_id}: {exc}", file=sys.stderr, flush=True)
        return now["status"]
    return status


def warm(store: RunStore, name: str, settings: Settings, stopping=lambda: False) -> None:
    """Load or compile the engine for ``settings.warmup``'s paths before the first claim: the worker's
    state is ``warming`` meanwhile (with the expected compile seconds when the cache is cold), then
    ``ready``. A warm-up that fails is logged and the worker goes on: its first run compiles instead."""
    store.set_worker(name, WARMING)
    if settings.warmup != "none":
        from sphflow import warmup

        names = [warmup.DEFAULT] if settings.warmup == "default" else list(warmup.PATHS)
        try:
            plan = warmup.plan(names)
            store.set_worker(name, WARMING, compile_s=plan.compile_s if any(plan.cold.values()) else None)
            warmup.warm_up(names, stopping=stopping)
        except Exception as exc:  # noqa: BLE001 - the runs themselves will compile what is missing
            print(f"sphflow worker {name}: warm-up failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
    store.set_worker(name, READY)


def worker_loop(settings: Settings, *, max_runs: int | None = None, idle_exit_s: float | None = None) -> int:
    """Claim and execute runs until stopped (SIGTERM/SIGINT), ``max_runs`` done or idle too long."""
    store = RunStore(settings.runs_dir)
    name = worker_name()
    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # a worker started by `sphflow serve` stops when that service is gone (even if killed)
    parent = int(os.environ.get("SPHFLOW_PARENT_PID", "0"))

    def stopping() -> bool:
        if parent and os.getppid() != parent:
            stop["now"] = True
        return stop["now"]

    done = 0
    try:
        warm(store, name, settings, stopping)
        idle_since = time.monotonic()
        while not stopping() and (max_runs is None or done < max_runs):
            record = store.claim(name)
            if record is None:
                if idle_exit_s is not None and time.monotonic() - idle_since > idle_exit_s:
                    break
                time.sleep(settings.poll_interval_s)
                continue
            execute(store, record, settings, stopping=stopping)
            done += 1
            idle_since = time.monotonic()
    finally:
        store.remove_worker(name)
    return done


def spawn_workers(settings: Settings, count: int, share: int | None = None) -> list[subprocess.Popen]:
    """Start ``count`` worker processes (``python -m api.worker``) sharing ``settings``.

    Each gets ``cores / share`` Numba threads (``share`` defaults to ``count``: pass the
    whole pool's size when replacing one worker of it)."""
    threads = settings.threads_per_worker or max(1, (os.cpu_count() or 1) // max(share or count, 1))
    env = {**os.environ, **settings.to_env(), "NUMBA_NUM_THREADS": str(threads), "SPHFLOW_PARENT_PID": str(os.getpid())}
    return [subprocess.Popen([sys.executable, "-m", "api.worker"], env=env) for _ in range(count)]


def stop_workers(processes: list[subprocess.Popen], timeout: float = 30.0, store: RunStore | None = None,
                 max_attempts: int | None = None) -> None:
    """SIGTERM, wait (a running run is requeued), then kill what is left and requeue its run."""
    for p in processes:
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + timeout
    for p in processes:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            # e.g. compiling on a cold cache, where no progress callback sees the request
            p.kill()
            p.wait()
            if store is not None:
                for run_id in store.running_on(f"local:{socket.gethostname()}:{p.pid}"):
                    store.requeue(run_id, max_attempts)


if __name__ == "__main__":
    worker_loop(Settings.from_env())
