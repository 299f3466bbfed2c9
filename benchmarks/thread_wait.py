"""How GNU OpenMP's idle threads wait, against the 2-thread speed-up (issue 35, part 2).

    python benchmarks/thread_wait.py                 # quiet, then beside one busy process
    python benchmarks/thread_wait.py --repeats 2 --no-load
    python benchmarks/thread_wait.py --spins 0 --points 2:300000:40 3:300000:12 --repeats 8 --no-load --out threads_repeated
                                                     # the 2-thread speed-up alone, many repeats

``import sphflow`` sets ``OMP_WAIT_POLICY=PASSIVE`` (docs/benchmarks/history.md: spinning idle
threads were ruinous beside another busy process). Passive threads sleep at once when a parallel
loop ends and are woken for the next one; a step runs some twenty parallel loops. libgomp's
``GOMP_SPINCOUNT`` lets them spin that many iterations first (about 0.1 ms at 1e5), then sleep.
Each point is ``benchmarks/scaling.py --point`` (the dam break, its own process) with the spin count
in its environment; the spin counts alternate within every repeat, and the table gives the median
and the best of the repeats (the machine's throughput is bimodal between identical processes:
compare the medians). The loaded rows run beside ``sh -c 'while :; do :; done'`` holding one core.
Writes ``benchmarks/results/thread_wait.md`` (and ``.csv``; ``--out`` names another stem).
"""

from __future__ import annotations

import argparse
import csv
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))
from scaling import _subprocess as scaling_point  # noqa: E402  (scaling.py --point in its own process)
SPINS = ("0", "100000")  # 0: passive, sphflow's setting before; 1e5: about 0.1 ms
POINTS = ((2, 30_000, 300), (3, 30_000, 100))  # dim, particles, steps


def point(dim: int, particles: int, steps: int, threads: int, spin: str) -> dict:
    return scaling_point([str(v) for v in ("--point", particles, dim, threads, steps)],
                         {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": spin})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--no-load", action="store_true", help="skip the rows beside a busy process")
    ap.add_argument("--spins", nargs="+", default=list(SPINS), help="GOMP_SPINCOUNT values (default: %(default)s)")
    ap.add_argument("--points", nargs="+", default=[f"{d}:{n}:{s}" for d, n, s in POINTS], help="dim:particles:steps")
    ap.add_argument("--out", default="thread_wait", help="results file stem (default: %(default)s)")
    args = ap.parse_args()
    spins = args.spins
    points = [tuple(int(v) for v in p.split(":")) for p in args.points]
    runs = []
    started = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    for load in (False,) if args.no_load else (False, True):
        # the busy loop in its own process group, so that killing the group ends the shell's loop too
        busy = subprocess.Popen(["timeout", "1800", "sh", "-c", "while :; do :; done"],
                                start_new_session=True) if load else None
        try:
            for rep in range(args.repeats):
                for dim, particles, steps in points:
                    for spin in spins if rep % 2 == 0 else spins[::-1]:
                        for threads in (1, 2):
                            r = point(dim, particles, steps, threads, spin)
                            runs.append({"load": load, "dim": dim, "particles": r["particles"], "threads": threads,
                                         "spin": spin, "repeat": rep, "M particle-steps/s": r["particle_steps_per_s"] / 1e6,
                                         "other jobs' cores": round(r["other_cores"], 2)})
                            print(runs[-1], flush=True)
        finally:
            if busy:
                os.killpg(busy.pid, signal.SIGKILL)
                busy.wait()
    RESULTS.mkdir(exist_ok=True)
    with open(RESULTS / f"{args.out}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, list(runs[0]))
        w.writeheader()
        w.writerows(runs)
    lines = ["# Idle threads' spin count against the 2-thread speed-up (`benchmarks/thread_wait.py`)", "",
             f"{started} to {time.strftime('%H:%M UTC', time.gmtime())}; {args.repeats} repeats; M particle-steps/s, "
             "median (best); speed-up: the medians' ratio.", "",
             "| beside a busy process | dim | particles | GOMP_SPINCOUNT | 1 thread | 2 threads | 2-thread speed-up | other jobs' cores |",
             "|---|---|---|---|---|---|---|---|"]
    for load in dict.fromkeys(r["load"] for r in runs):
        for dim, particles, _ in points:
            for spin in spins:
                rows = {t: [r for r in runs if (r["load"], r["dim"], r["spin"], r["threads"]) == (load, dim, spin, t)
                            and abs(r["particles"] / particles - 1) < 0.1] for t in (1, 2)}
                rate = {t: [r["M particle-steps/s"] for r in rows[t]] for t in (1, 2)}
                med = {t: statistics.median(rate[t]) for t in (1, 2)}
                others = [r["other jobs' cores"] for t in (1, 2) for r in rows[t]]
                lines.append(f"| {'yes' if load else 'no'} | {dim} | {rows[1][0]['particles']:,} | {spin} | "
                             f"{med[1]:.3f} ({max(rate[1]):.3f}) | {med[2]:.3f} ({max(rate[2]):.3f}) | "
                             f"{med[2] / med[1]:.2f} | {min(others):.2f}-{max(others):.2f} |")
    (RESULTS / f"{args.out}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
