"""The whole benchmark suite with one command (issue 5).

    python benchmarks/run_all.py --quick    # under 15 minutes on the 2-core CI kind
    python benchmarks/run_all.py            # full mode (about two hours)

Runs, in order, each in its own process: cost against error for every validation case
(``cost_error.py``), scaling, memory and compile time (``scaling.py``), and the peers
side by side (``peers/run_peers.py``; it installs nothing: run ``benchmarks/peers/setup.sh``
once first, else it is skipped with a note). The tables land in ``benchmarks/results/`` (``results/quick/`` in quick mode);
``docs/benchmarks.md`` discusses them. The stability sweep (``stability_sweep.py``) is
separate: its full mode alone takes over an hour.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PEERS_PYTHON = HERE / "peers" / ".venv" / "bin" / "python"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    flag = ["--quick"] if args.quick else []
    results = HERE / "results" / ("quick" if args.quick else "")  # quick never overwrites full
    results.mkdir(parents=True, exist_ok=True)
    steps = [("cost against error", HERE / "cost_error.py", []), ("scaling", HERE / "scaling.py", [])]
    if PEERS_PYTHON.exists():
        steps.append(("peers", HERE / "peers" / "run_peers.py", ["--out-dir", str(results)]))
    else:
        print(f"peers skipped: {PEERS_PYTHON} missing (run benchmarks/peers/setup.sh once)", flush=True)
    timings = []
    failed = []
    for name, script, extra in steps:
        t0 = time.perf_counter()
        print(f"== {name}: {script.name} {' '.join(flag)}", flush=True)
        code = subprocess.call([sys.executable, str(script), *flag, *extra])
        timings.append((name, time.perf_counter() - t0, code))
        if code:
            failed.append(name)
    machine = f"{platform.machine()} {platform.processor() or ''}, {platform.python_version()}"
    lines = [f"# Benchmark suite ({'quick' if args.quick else 'full'}), {time.strftime('%Y-%m-%d %H:%M')}", "",
             f"Machine: {machine}", "", "| part | wall time | exit |", "|---|---|---|"]
    lines += [f"| {n} | {t / 60:.1f} min | {c} |" for n, t, c in timings]
    (results / "suite.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
