"""Scaling (issue 5, part 2): throughput against problem size, threads, memory, compile time.

    python benchmarks/scaling.py            # 2D 1e3..1e6 particles, 3D 3e3..1e6, 1 and 2 threads
    python benchmarks/scaling.py --quick    # 2D to 1e5, 3D to 3e4
    python benchmarks/scaling.py --compare OLD_TREE --dim 3 --sizes 30000 300000 1000000 --steps 40 10 4
                                            # the same points with an older tree's sphflow (PYTHONPATH) and
                                            # this one's, side by side, one point at a time

Every point runs in its own process (``--point``), so peak memory (``ru_maxrss``) and the
thread count belong to that point alone. A point builds a dam break with about the
asked number of particles, runs a few steps to compile or load and warm up, then times
a fixed number of steps. Memory per particle is marginal: the growth of the peak resident set
from the next smaller size to this one over the growth in particles (the fixed part,
Python, Numba and the compiled code, about 240 MB, cancels).
The peak resident set over the particles (all counted, the fixed part included) is given too:
the figure a run of that size needs. The parent process finds each size's ``dx`` once and
hands it to the points, so a point builds its particles once (as a run does).
Compile time: the tiny scene with an empty cache folder (cold) and again (warm).
Writes ``benchmarks/results/scaling.csv`` and ``scaling.md`` (``--compare``: ``scaling_compare_<dim>d.md``).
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


def dam_break_for(particles: int, dim: int, dx: float | None = None):
    """A Martin & Moyce dam break (a x 2a column, tank 5a) with about ``particles`` particles
    (or at spacing ``dx``)."""
    import sphflow

    a = 0.05715
    if dx:
        s = sphflow.scenes.dam_break(column_width=a, dx=dx, dim=dim, t_end=1.0, output_interval=1.0)
        return s, _count(s)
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


def _busy_seconds() -> float:
    """CPU seconds the whole machine has been busy (``/proc/stat``; 0 where there is none)."""
    try:
        fields = [float(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except OSError:
        return 0.0
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0.0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class OtherLoad:
    """Cores the rest of the machine kept busy while the block ran (a shared machine: a 2-thread
    figure taken while another job held a core is no speed-up measurement)."""

    def __enter__(self):
        self.t, self.busy, self.own = time.perf_counter(), _busy_seconds(), _own_seconds()
        return self

    def __exit__(self, *exc):
        wall = time.perf_counter() - self.t
        self.cores = max(0.0, (_busy_seconds() - self.busy) - (_own_seconds() - self.own)) / max(wall, 1e-9)
        return False


def _count(s) -> int:
    from sphflow.derived import derive
    from sphflow.particles import build_particles

    return build_particles(s, derive(s)).n


def run_point(particles: int, dim: int, threads: int, steps: int, dx: float | None = None) -> dict:
    import numba

    from sphflow.overrides import with_paths
    from sphflow.runner import Simulation

    s, n = dam_break_for(particles, dim, dx)
    s = with_paths(s, {"numerics.threads": threads})
    numba.set_num_threads(threads)
    sim = Simulation(s)
    sim.advance(1.0, 3)  # compile / load and warm
    t0 = time.perf_counter()
    done = 0
    with OtherLoad() as load:
        while done < steps:
            before = sim.steps
            sim.advance(1.0, steps - done)
            done += sim.steps - before
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"dim": dim, "particles": sim.state.n, "threads": threads, "steps": done, "wall_s": wall,
            "particle_steps_per_s": sim.state.n * done / wall, "peak_rss_bytes": rss,
            "peak_bytes_per_particle": rss / sim.state.n, "neighbour_capacity": sim.neighbour_capacity,
            "other_cores": load.cores}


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
    ap.add_argument("--dx", type=float, default=None, help="with --point: the spacing (found by the parent)")
    ap.add_argument("--compile", action="store_true")
    ap.add_argument("--compare", metavar="OLD_TREE", help="run every point with this tree's sphflow too")
    ap.add_argument("--dim", type=int, default=3)
    ap.add_argument("--sizes", nargs="*", type=int, default=[30_000, 300_000, 1_000_000])
    ap.add_argument("--steps", nargs="*", type=int, default=[40, 10, 4])
    args = ap.parse_args()
    if args.point:
        print(json.dumps(run_point(*args.point, dx=args.dx)))
        return
    if args.compare:
        compare(args.compare, args.dim, args.sizes, args.steps)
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
    sizes3 = [3_000, 30_000] if args.quick else [3_000, 30_000, 300_000, 1_000_000]
    rows = []
    for dim, sizes in ((2, sizes2), (3, sizes3)):
        for particles in sizes:
            # about 2e7 particle-steps per point at most, at least 10 steps
            steps = max(10, min(2000, int(2e7 / particles / (1 if args.quick else 0.5))))
            if args.quick:
                steps = max(10, steps // 4)
            dx = dam_break_for(particles, dim)[0].dx
            for threads in (1, 2):
                row = _subprocess(["--point", str(particles), str(dim), str(threads), str(steps), "--dx", repr(dx)])
                rows.append(row)
                print(row, flush=True)
    compile_s = compile_times()
    write_report(rows, compile_s)


def compare(old_tree: str, dim: int, sizes: list[int], steps: list[int]) -> None:
    """Each point with ``old_tree`` on PYTHONPATH and with this tree, one after the other."""
    here = str(Path(__file__).resolve().parents[1])
    rows = []
    for particles, nsteps in zip(sizes, steps):
        dx = dam_break_for(particles, dim)[0].dx
        for threads in (1, 2):
            for label, tree in (("before", old_tree), ("after", here)):
                row = _subprocess(["--point", str(particles), str(dim), str(threads), str(nsteps), "--dx", repr(dx)],
                                  {"PYTHONPATH": tree})
                row["tree"] = label
                rows.append(row)
                print(row, flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    lines = [f"# Scaling before and after ({dim}D dam break, all particles counted; one invocation)", "",
             f"before: {old_tree}; after: {here}", "",
             "| particles | threads | tree | steps | particle-steps/s | per thread | 2-thread speed-up "
             "| peak RSS | peak RSS / particle | list capacity | other jobs' cores |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    one = {(r["particles"], r["tree"]): r for r in rows if r["threads"] == 1}
    for r in rows:
        speedup = r["particle_steps_per_s"] / one[(r["particles"], r["tree"])]["particle_steps_per_s"]
        lines.append(f"| {r['particles']:,} | {r['threads']} | {r['tree']} | {r['steps']} "
                     f"| {r['particle_steps_per_s']:,.0f} | {r['particle_steps_per_s'] / r['threads']:,.0f} "
                     f"| {'' if r['threads'] == 1 else f'{speedup:.2f}'} | {r['peak_rss_bytes'] / 2**20:,.0f} MiB "
                     f"| {r['peak_rss_bytes'] / r['particles'] / 1e3:.2f} KB | {r.get('neighbour_capacity', '')} "
                     f"| {r['other_cores']:.2f} |")
    lines.append("")
    (RESULTS / f"scaling_compare_{dim}d.md").write_text("\n".join(lines))
    with (RESULTS / f"scaling_compare_{dim}d.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=sorted({k for r in rows for k in r}))
        w.writeheader()
        w.writerows(rows)
    print("\n".join(lines))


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
             "| dim | particles | threads | steps | wall_s | particle-steps/s | 2-thread speed-up | bytes/particle "
             "| peak RSS / particle | other jobs' cores |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    one = {(r["dim"], r["particles"]): r for r in rows if r["threads"] == 1}
    for r in rows:
        speedup = r["particle_steps_per_s"] / one[(r["dim"], r["particles"])]["particle_steps_per_s"]
        lines.append(f"| {r['dim']} | {r['particles']:,} | {r['threads']} | {r['steps']:,} | {r['wall_s']:.2f} "
                     f"| {r['particle_steps_per_s']:,.0f} | {speedup:.2f} | {r['bytes_per_particle']:,.0f} "
                     f"| {r['peak_rss_bytes'] / r['particles']:,.0f} | {r['other_cores']:.2f} |")
    lines += ["", "bytes/particle: marginal peak resident memory (see the module docstring); peak RSS per "
              "point is in scaling.csv.", "",
              f"Numba compilation of the engine (tiny scene, process start to end): cold cache "
              f"{compile_s['cold_s']:.1f} s, warm cache {compile_s['warm_s']:.1f} s.", ""]
    (RESULTS / "scaling.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
