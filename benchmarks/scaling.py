"""Scaling (issue 5, part 2): throughput against problem size, threads, memory, compile time.

    python benchmarks/scaling.py            # 2D 1e3..1e6 particles, 3D to ~3e5, 1 and 2 threads
    python benchmarks/scaling.py --quick    # 2D to 1e5, 3D to 3e4

Every point runs in its own process (``--point``), so peak memory (``ru_maxrss``) and the
thread count belong to that point alone. A point builds a dam break with about the
asked number of particles, runs a few steps to compile or load and warm up, then times
a fixed number of steps. Memory per particle is marginal: the growth of the peak resident set
from the next smaller size to this one over the growth in particles (the fixed part,
Python, Numba and the compiled code, about 240 MB, cancels).
Compile time: the tiny scene with an empty cache folder (cold) and again (warm).
Writes ``benchmarks/results/scaling.csv`` and ``scaling.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def dam_break_for(particles: int, dim: int):
    """A Martin & Moyce dam break (a x 2a column, tank 5a) with about ``particles`` particles."""
    import sphflow

    a = 0.05715
    # fluid a x 2a plus walls: solve for dx from a count of the 5a x 2.4a tank section
    if dim == 2:
        dx = a * math.sqrt(2.0 / particles) * 1.5
    else:
        dx = a * (2.0 * 0.5 / particles) ** (1 / 3) * 1.6
    for _ in range(8):  # refine dx on the real count
        s = sphflow.scenes.dam_break(column_width=a, dx=dx, dim=dim, t_end=1.0, output_interval=1.0)
        n = _count(s)
        dx *= (n / particles) ** (1 / dim)
        if abs(n / particles - 1) < 0.05:
            break
    return s, n


def _count(s) -> int:
    from sphflow.derived import derive
    from sphflow.particles import build_particles

    return build_particles(s, derive(s)).n


def run_point(particles: int, dim: int, threads: int, steps: int) -> dict:
    import numba

    from sphflow.runner import Simulation

    s, n = dam_break_for(particles, dim)
    s = s.model_copy(update={"numerics": s.numerics.model_copy(update={"threads": threads})})
    numba.set_num_threads(threads)
    sim = Simulation(s)
    sim.advance(1.0, 3)  # compile / load and warm
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        before = sim.steps
        sim.advance(1.0, steps - done)
        done += sim.steps - before
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"dim": dim, "particles": sim.state.n, "threads": threads, "steps": done, "wall_s": wall,
            "particle_steps_per_s": sim.state.n * done / wall, "peak_rss_bytes": rss}


def _subprocess(args: list[str], env: dict | None = None) -> dict:
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, check=True,
                         env={**os.environ, **(env or {})})
    return json.loads(out.stdout.strip().splitlines()[-1])


def compile_times() -> dict:
    with tempfile.TemporaryDirectory() as cache:
        cold = _subprocess(["--compile"], {"NUMBA_CACHE_DIR": cache})
        warm = _subprocess(["--compile"], {"NUMBA_CACHE_DIR": cache})
    return {"cold_s": cold["seconds"], "warm_s": warm["seconds"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--point", nargs=4, type=int, metavar=("PARTICLES", "DIM", "THREADS", "STEPS"))
    ap.add_argument("--compile", action="store_true")
    args = ap.parse_args()
    if args.point:
        print(json.dumps(run_point(*args.point)))
        return
    if args.compile:
        t0 = time.perf_counter()
        import sphflow

        sphflow.run(sphflow.scenes.hydrostatic(depth=0.02, width=0.02, dx=0.002, t_end=0.002))
        print(json.dumps({"seconds": time.perf_counter() - t0}))
        return

    global RESULTS
    if args.quick:  # quick results never overwrite the full ones
        RESULTS = RESULTS / "quick"
    sizes2 = [1_000, 10_000, 100_000] if args.quick else [1_000, 10_000, 100_000, 1_000_000]
    sizes3 = [3_000, 30_000] if args.quick else [3_000, 30_000, 300_000]
    rows = []
    for dim, sizes in ((2, sizes2), (3, sizes3)):
        for particles in sizes:
            # about 2e7 particle-steps per point at most, at least 10 steps
            steps = max(10, min(2000, int(2e7 / particles / (1 if args.quick else 0.5))))
            if args.quick:
                steps = max(10, steps // 4)
            for threads in (1, 2):
                row = _subprocess(["--point", str(particles), str(dim), str(threads), str(steps)])
                rows.append(row)
                print(row, flush=True)
    compile_s = compile_times()
    write_report(rows, compile_s)


def marginal_memory(rows: list[dict]) -> None:
    """``bytes_per_particle``: peak-RSS growth over particle growth from the next smaller size."""
    for r in rows:
        smaller = [q for q in rows if q["dim"] == r["dim"] and q["threads"] == r["threads"]
                   and q["particles"] < r["particles"]]
        if smaller:
            q = max(smaller, key=lambda q: q["particles"])
            r["bytes_per_particle"] = (r["peak_rss_bytes"] - q["peak_rss_bytes"]) / (r["particles"] - q["particles"])
        else:
            r["bytes_per_particle"] = math.nan


def write_report(rows: list[dict], compile_s: dict) -> None:
    marginal_memory(rows)
    RESULTS.mkdir(parents=True, exist_ok=True)
    with (RESULTS / "scaling.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ["# Scaling (dam break, all particles counted)", "",
             "| dim | particles | threads | steps | wall_s | particle-steps/s | 2-thread speed-up | bytes/particle |",
             "|---|---|---|---|---|---|---|---|"]
    one = {(r["dim"], r["particles"]): r for r in rows if r["threads"] == 1}
    for r in rows:
        speedup = r["particle_steps_per_s"] / one[(r["dim"], r["particles"])]["particle_steps_per_s"]
        lines.append(f"| {r['dim']} | {r['particles']:,} | {r['threads']} | {r['steps']:,} | {r['wall_s']:.2f} "
                     f"| {r['particle_steps_per_s']:,.0f} | {speedup:.2f} | {r['bytes_per_particle']:,.0f} |")
    lines += ["", "bytes/particle: marginal peak resident memory (see the module docstring); peak RSS per "
              "point is in scaling.csv.", "",
              f"Numba compilation of the engine (tiny scene, process start to end): cold cache "
              f"{compile_s['cold_s']:.1f} s, warm cache {compile_s['warm_s']:.1f} s.", ""]
    (RESULTS / "scaling.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
