"""Where a step's time goes (issue 35): a WCSPH dam-break step taken phase by phase, each timed.

    python benchmarks/phase_profile.py                  # 3D at 3e4, 3e5, 1e6 particles, 1 and 2 threads
    python benchmarks/phase_profile.py --sizes 30000 --dim 2
    python benchmarks/phase_profile.py --point 300000 3 2 10    # one point (particles, dim, threads, steps)

Every point runs in its own process. It builds the dam break of ``benchmarks/scaling.py``, takes a
few compiled steps (``step_until``) to load and warm the code, then, three times over, takes
``steps`` steps with the compiled stepper and ``steps`` through the same compiled phases called one at a time from Python, in the order of
:func:`sphflow.engine.integrator.wcsph_start` and ``wcsph_body``, timing each:

    cell sort        kick, drift, bin, counting sort and the permutation of the carried arrays
    wall ghost fit   the wall ghost velocities: a least-squares fit around each wall particle's mirror point
    wall pressure    the wall pressure (Adami 2012)
    pass A           the neighbour search with the lists it stores, drho/dt, the velocity gradient (frames)
    pass B           the pair forces over the lists
    update           density drift, pressure, the last half kick, the fluid scan (the time-step limits)
    frame output     Simulation.frame (state in particle-id order) and the NetCDF append of one frame

The neighbour lists are built inside pass A (one pass finds the pairs and sums over them), so
they have no time of their own. The dam break's defaults take no solver (explicit viscous step,
WCSPH): the solver-iteration phase is 0 there. The phases' sum is checked against the same steps
taken by the compiled stepper (``stepper``): the per-step Python work of the driven loop is the
difference. Each figure is the smallest of the three (the machine is shared); ``other jobs' cores``
is the most the rest of the machine kept busy meanwhile. Writes ``benchmarks/results/phase_profile.md`` (and ``.csv``).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
REPEATS = 3
PHASES = ("cell sort", "wall ghost fit", "wall pressure", "pass A", "pass B", "update", "frame output")


def run_point(particles: int, dim: int, threads: int, steps: int) -> dict:
    import numba
    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from scaling import OtherLoad, dam_break_for

    from sphflow.engine.boundary import wall_ghost_velocity, wall_pressure_adami2012
    from sphflow.engine.forces import accelerations, density_rate_and_gradient, pressure_morris1997
    from sphflow.engine.integrator import drift, drift_fluid, kick, scan_fluid, sort_by_cell
    from sphflow.overrides import with_paths
    from sphflow.runner import Simulation
    from sphflow.trajectory import TrajectoryWriter

    s, _ = dam_break_for(particles, dim)
    s = with_paths(s, {"numerics.threads": threads})
    numba.set_num_threads(threads)
    sim = Simulation(s)
    assert sim.scenario.numerics.pressure_solver == "wcsph" and sim.viscous_solver.mode == 0, sim.choice.line()
    sim.advance(1.0, 3)  # load and warm the compiled stepper
    ps, grid, phys, ctl = sim.state, sim.grid, sim.physics, sim.controls
    sa = sim._carried
    heat_on = bool(phys.heat_on)
    times = dict.fromkeys(PHASES, 0.0)

    def step(dt: float, with_gradient: bool) -> None:
        nb = sim.neighbours
        t = time.perf_counter()
        kick(ps.vel, ps.acc, ps.kind, 0.5 * dt)
        drift(ps.pos, ps.vel, dt, grid.lo, grid.length, grid.periodic)
        row = sort_by_cell(grid, nb, ps.pos, ps.kind, sa[0], sa[1], sa[2], sa[3], sa[4], sa[5], heat_on, False)
        assert row < 0
        t1 = time.perf_counter()
        wall_ghost_velocity(ps, grid, nb, phys, ps.vel)
        t2 = time.perf_counter()
        largest = density_rate_and_gradient(ps, grid, nb, phys, with_gradient)
        assert largest <= nb.nbr.shape[1], "lists full: rerun (the stepper grows them)"
        t3 = time.perf_counter()
        drift_fluid(ps.rho, ps.drho, ps.kind, dt)
        pressure_morris1997(ps.rho, ps.kind, phys.rho0, phys.c0, ps.p)
        t4 = time.perf_counter()
        wall_pressure_adami2012(ps, grid, nb, phys)
        t5 = time.perf_counter()
        accelerations(ps, grid, nb, phys, True)
        t6 = time.perf_counter()
        kick(ps.vel, ps.acc, ps.kind, 0.5 * dt)
        scan_fluid(ps.pos, ps.vel, ps.acc, ps.rho, ps.eta, ps.kind, phys.rho0, ctl.walls_eta, phys.pair_corrected,
                   ps.kernel_correction)
        t7 = time.perf_counter()
        times["cell sort"] += t1 - t
        times["wall ghost fit"] += t2 - t1
        times["wall pressure"] += t5 - t4
        times["pass A"] += t3 - t2
        times["pass B"] += t6 - t5
        times["update"] += (t4 - t3) + (t7 - t6)

    dt = float(sim.log.dt[0])
    step(dt, bool(ctl.gradient_always))  # compiles sort_by_cell alone (inlined in the stepper)
    # a shared machine's speed wanders: the stepper and the driven steps alternate, REPEATS times,
    # and each figure is its smallest
    best = dict.fromkeys(PHASES, float("inf"))
    stepper = float("inf")
    cores = []
    for _ in range(REPEATS):
        with OtherLoad() as load:
            t0 = time.perf_counter()
            done = 0
            while done < steps:
                before = sim.steps
                sim.advance(1.0, steps - done)
                done += sim.steps - before
            stepper = min(stepper, (time.perf_counter() - t0) / steps)
            dt = float(sim.log.dt[0])
            for k in times:
                times[k] = 0.0
            for _ in range(steps):
                step(dt, bool(ctl.gradient_always))
            for k in times:
                best[k] = min(best[k], times[k] / steps)
        cores.append(load.cores)
    with tempfile.TemporaryDirectory() as tmp:
        writer = TrajectoryWriter(Path(tmp) / "t.nc", dim=dim, fields=sim.output_fields, kind=ps.by_id("kind"),
                                  mass=ps.by_id("mass"), attributes={})
        writer.append([sim.frame()])  # the first append opens the file
        frames = 3
        t = time.perf_counter()
        for _ in range(frames):
            writer.append([sim.frame()])
        frame_s = (time.perf_counter() - t) / frames
        frame_bytes = os.path.getsize(Path(tmp) / "t.nc") / (frames + 1)
    per_step = dict(best)
    per_step["frame output"] = frame_s
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"dim": dim, "particles": int(ps.n), "fluid": int(np.sum(ps.kind == 0)), "threads": threads, "steps": steps,
            "stepper_s": stepper, **{f"{k}_s": v for k, v in per_step.items()},
            "frame_bytes": frame_bytes, "neighbours": int(sim.log.largest_neighbours[0]), "peak_rss_bytes": rss,
            "other_cores": max(cores)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--point", nargs=4, type=int, metavar=("PARTICLES", "DIM", "THREADS", "STEPS"))
    ap.add_argument("--sizes", nargs="*", type=int, default=[30_000, 300_000, 1_000_000])
    ap.add_argument("--dim", type=int, default=3)
    ap.add_argument("--out", default="phase_profile")
    args = ap.parse_args()
    if args.point:
        print(json.dumps(run_point(*args.point)))
        return
    rows = []
    for particles in args.sizes:
        steps = max(3, min(20, int(3e6 / particles)))
        for threads in (1, 2):
            out = subprocess.run([sys.executable, __file__, "--point", str(particles), str(args.dim), str(threads),
                                  str(steps)], capture_output=True, text=True, check=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(row, flush=True)
    write_report(rows, args.out)


def write_report(rows: list[dict], name: str) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    with (RESULTS / f"{name}.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    one = {(r["dim"], r["particles"]): r for r in rows if r["threads"] == 1}
    lines = [f"# Phase profile of a WCSPH dam-break step ({rows[0]['dim']}D; benchmarks/phase_profile.py)", "",
             "Milliseconds per step (frame output: per frame); in brackets the 2-thread speed-up of the phase.", "",
             "| particles (fluid) | threads | " + " | ".join(PHASES) + " | sum of step phases | compiled stepper |"
             " neighbours | MB per frame | other jobs' cores |",
             "|---" * (len(PHASES) + 7) + "|"]
    for r in rows:
        base = one[(r["dim"], r["particles"])]
        cells = []
        for k in PHASES:
            v = r[f"{k}_s"] * 1e3
            cells.append(f"{v:,.1f}" if r["threads"] == 1 else f"{v:,.1f} ({base[f'{k}_s'] / r[f'{k}_s']:.2f}x)")
        total = sum(r[f"{k}_s"] for k in PHASES if k != "frame output")
        btotal = sum(base[f"{k}_s"] for k in PHASES if k != "frame output")
        tot = f"{total * 1e3:,.1f}" + ("" if r["threads"] == 1 else f" ({btotal / total:.2f}x)")
        st = f"{r['stepper_s'] * 1e3:,.1f}" + ("" if r["threads"] == 1 else f" ({base['stepper_s'] / r['stepper_s']:.2f}x)")
        lines.append(f"| {r['particles']:,} ({r['fluid']:,}) | {r['threads']} | " + " | ".join(cells)
                     + f" | {tot} | {st} | {r['neighbours']} | {r['frame_bytes'] / 1e6:.1f} | {r['other_cores']:.2f} |")
    lines.append("")
    (RESULTS / f"{name}.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
