"""Schema-driven attack on a live service: several schemathesis clients at once, plus readers.

    python tools/fuzz_service.py --clients 2 --seconds 300          # the issue-16 check
    python tools/fuzz_service.py --clients 8 --seconds 300 --json   # one JSON line of counts

Starts `sphflow serve` (the supervisor, one worker) on a loopback port over a fresh runs
folder holding one finished run, then runs ``--clients`` schemathesis processes at the
same time against its OpenAPI document (all phases: examples, coverage, fuzzing,
stateful; check ``not_a_server_error``), each in passes with new seeds until
``--seconds`` are up, and ``--readers`` threads reading that run's frames, diagnostics,
preview and trajectory meanwhile (the reads that crashed the service before). Counts
every request and answer from the clients' NDJSON reports; a crash shows as a restart
of the API process (``/health`` restarts) or the supervisor gone.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
SEED_RUN = {"depth": 0.04, "width": 0.04, "dx": 0.002, "t_end": 0.05}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def seed_run(runs: Path) -> str:
    """One finished run in ``runs``, executed in this process as a worker would."""
    from api.settings import Settings
    from api.store import RunStore
    from api.worker import execute
    from sphflow.overrides import from_scene

    store = RunStore(runs)
    s = from_scene("hydrostatic", SEED_RUN)
    record = store.create(s.model_dump_json(), name="seed", particles=1, t_end=s.t_end, max_wall_time_s=60)
    execute(store, store.claim("local:seed:0"), Settings(runs_dir=runs, workers=0))
    return record["id"]


def _client(url: str, deadline: float, out: Path, k: int, results: list) -> None:
    passes = 0
    while (left := deadline - time.monotonic()) > 5:
        report = out / f"client-{k}-pass-{passes}.ndjson"
        cmd = [str(Path(sys.executable).with_name("schemathesis")), "run", f"{url}/openapi.json",
               "-c", "not_a_server_error", "-n", "25", "--max-time", str(int(left)),
               "--seed", str(int.from_bytes(os.urandom(4), "big")),
               "--report", "ndjson", "--report-ndjson-path", str(report)]
        log = open(out / f"client-{k}-pass-{passes}.log", "w")
        code = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=out)
        log.close()
        results.append({"client": k, "pass": passes, "exit": code, "report": str(report)})
        passes += 1


def _readers(url: str, run_id: str, deadline: float, threads: int, counts: collections.Counter) -> list:
    paths = [f"/runs/{run_id}/frames/-1", f"/runs/{run_id}/frames/2?variables=x,y,pressure",
             f"/runs/{run_id}/diagnostics", f"/runs/{run_id}/preview.png", f"/runs/{run_id}/trajectory.nc"]
    lock = threading.Lock()

    def loop(i: int) -> None:
        with httpx.Client(base_url=url, timeout=60) as c:
            k = i
            while time.monotonic() < deadline:
                try:
                    status = c.get(paths[k % len(paths)]).status_code
                except httpx.TransportError as err:
                    status = type(err).__name__
                with lock:
                    counts[status] += 1
                k += 1

    out = [threading.Thread(target=loop, args=(i,), daemon=True) for i in range(threads)]
    for t in out:
        t.start()
    return out


def _tally(results: list) -> dict:
    statuses, checks, per_client = collections.Counter(), collections.Counter(), collections.Counter()
    failures = []
    for r in results:
        path = Path(r["report"])
        if not path.exists():
            continue
        for line in path.open():
            event = json.loads(line)
            finished = event.get("ScenarioFinished")
            if not finished:
                continue
            for case_id, interaction in (finished["recorder"].get("interactions") or {}).items():
                response = interaction.get("response")
                statuses[response["status_code"] if response else "no response"] += 1
                per_client[str(r.get("client"))] += 1
            for case_id, results_ in (finished["recorder"].get("checks") or {}).items():
                for check in results_:
                    checks[check["status"]] += 1
                    if check["status"] != "success" and len(failures) < 20:
                        case = finished["recorder"]["cases"].get(case_id, {}).get("value", {})
                        failures.append(f"{case.get('method')} {case.get('path')}: {check['name']}")
    return {"requests": sum(statuses.values()), "statuses": dict(sorted(statuses.items(), key=str)),
            "server_errors": sum(n for s, n in statuses.items() if isinstance(s, int) and s >= 500),
            "checks": dict(checks), "failures": failures, "per_client": dict(per_client)}


def fuzz(clients: int, seconds: float, readers: int, out: Path, workers: int = 1) -> dict:
    runs = out / "runs"
    run_id = seed_run(runs)
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    env = {**os.environ, "SPHFLOW_MAX_PARTICLES": "3000", "SPHFLOW_MAX_QUEUED": "50", "SPHFLOW_MAX_WALL_TIME_S": "20",
           "SPHFLOW_THREADS_PER_WORKER": "1"}
    log = open(out / "serve.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "sphflow.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
                             "--runs-dir", str(runs), "--workers", str(workers)], env=env, stdout=log,
                            stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        with httpx.Client(base_url=url, timeout=10) as c:
            for _ in range(300):
                try:
                    if c.get("/health").status_code == 200:
                        break
                except httpx.TransportError:
                    time.sleep(0.2)
            deadline = time.monotonic() + seconds
            read_counts: collections.Counter = collections.Counter()
            threads = _readers(url, run_id, deadline, readers, read_counts)
            results: list = []
            fuzzers = [threading.Thread(target=_client, args=(url, deadline, out, k, results)) for k in range(clients)]
            for t in fuzzers:
                t.start()
            for t in fuzzers + threads:
                t.join()
            health = c.get("/health").json()
    finally:
        alive = proc.poll() is None
        if alive:
            proc.send_signal(signal.SIGTERM)
            proc.wait(60)
        log.close()
    served = (out / "serve.log").read_text()
    summary = _tally(results)
    summary.update({
        "clients": clients, "seconds": seconds, "passes": len(results),
        "client_exits": collections.Counter(r["exit"] for r in results),
        "readers": dict(read_counts), "api_restarts": health["restarts"],
        "crash_lines": served.count("exited with"), "supervisor_alive_at_end": alive,
    })
    return summary


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clients", type=int, default=2)
    p.add_argument("--seconds", type=float, default=300)
    p.add_argument("--readers", type=int, default=4, help="threads reading a run's files meanwhile")
    p.add_argument("--out", help="folder for the runs, logs and reports (default a temporary one)")
    p.add_argument("--json", action="store_true", help="print the counts as one JSON line")
    args = p.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="sphflow-fuzz-"))
    out.mkdir(parents=True, exist_ok=True)
    summary = fuzz(args.clients, args.seconds, args.readers, out)
    summary["client_exits"] = {str(k): v for k, v in summary["client_exits"].items()}
    summary["readers"] = {str(k): v for k, v in summary["readers"].items()}
    summary["out"] = str(out)
    print(json.dumps(summary) if args.json else json.dumps(summary, indent=2))
    ok = summary["server_errors"] == 0 and summary["api_restarts"] == 0 and summary["supervisor_alive_at_end"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
