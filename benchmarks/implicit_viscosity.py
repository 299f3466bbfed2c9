"""The implicit viscous step against the explicit one on stiff yield-stress columns.

    python benchmarks/implicit_viscosity.py            # H/dx = 20, J = 10, 1e3, 1e4 (about 15 min)
    python benchmarks/implicit_viscosity.py --quick    # H/dx = 10
    python benchmarks/implicit_viscosity.py --melting [T_END]  # the 3D melting run at J_solid = 1e4 (long)
    python benchmarks/implicit_viscosity.py --melting --pressure isph  # the same with the ISPH pressure (10 min)
    python benchmarks/implicit_viscosity.py --melting --pressure implicit_wcsph  # implicit WCSPH (no explicit run)
    python benchmarks/implicit_viscosity.py --defaults  # J = 10, 1e4, 1e6 at the defaults, wall against J = 10

The stability sweep's slump (a square Mendes-Dutra column, tau0 = 0.1 rho g H, n = 0.5,
run until it stops or 0.6 s), side by side in one process after a warm-up that compiles
everything: the explicit scheme at the old default factor 0.02 and at the new 0.04, and
the implicit step at its defaults. Deposit height and half-width against the explicit
run at 0.02; wall time and its ratios; the J = 10 -> 1e4 wall-time ratio per solver.
Results: results/implicit_viscosity.{csv,md} (quick: results/quick/).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path


import sphflow
from sphflow.fields import fluid_mask

RESULTS = Path(__file__).resolve().parent / "results"
H, G, RHO0 = 0.1, 9.81, 1000.0
SOLVERS = (("explicit", 0.02), ("explicit", 0.04), ("implicit", 0.04))


def slump(j: float, per_height: int, solver: str | None, factor: float | None, t_end: float = 0.6) -> sphflow.Scenario:
    """The stability sweep's slump at jump number ``j``; ``solver`` / ``factor`` None: the defaults."""
    gamma = math.sqrt(G / H)
    tau0 = 0.1 * RHO0 * G * H
    law = {"model": "mendes_dutra", "J": j, "n": 0.5, "shear_rate_scale": gamma, "viscosity_scale": tau0 / gamma}
    chosen = {k: v for k, v in (("viscosity_solver", solver), ("viscous_dt_factor", factor)) if v is not None}
    return sphflow.scenes.slump(column_width=H, column_height=H, dx=H / per_height, rheology=law, t_end=t_end,
                                output_interval=0.02, **chosen)


def measure(s: sphflow.Scenario) -> dict:
    t0 = time.perf_counter()
    ds = sphflow.run(s)
    wall = time.perf_counter() - t0
    f = fluid_mask(ds)
    x, y = ds.x.values[-1, f], ds.y.values[-1, f]
    a = ds.attrs
    return dict(wall_s=wall, steps=int(a["steps"]), sim_time_s=float(ds.time.values[-1]),
                viscosity_solver=json.loads(a["numerics"])["viscosity_solver"],
                pressure_solver=json.loads(a["numerics"])["pressure"]["solver"],
                iterations_per_step=float(a["implicit_viscous_iterations_per_step"]),
                height=float(y.max()), half_width=float(0.5 * (x.max() - x.min())),
                particles=int(ds.sizes["particle"]), status=a["status"])


def slumps(per_height: int) -> list[dict]:
    # warm-up: compile (or load) every path once, so no timing below counts compilation
    for solver, factor in SOLVERS:
        sphflow.run(slump(10.0, 10, solver, factor, t_end=0.02))
    rows = []
    for j in (10.0, 1e3, 1e4):
        for solver, factor in SOLVERS:
            row = dict(J=j, per_height=per_height, solver=solver, factor=factor,
                       **measure(slump(j, per_height, solver, factor)))
            rows.append(row)
            print(" ".join(f"{k}={v:.5g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    return rows


DEFAULTS_J = (10.0, 1e4, 1e6)


def defaults_by_j(per_height: int, rounds: int = 2) -> None:
    """The same slump at J = 10, 1e4 and 1e6 with every numerics value at its default (the
    automatic choices), ``rounds`` rounds with the J values alternating, after a warm-up that
    compiles every path they take; the wall time of each J over J = 10's, round by round."""
    for j in DEFAULTS_J:
        sphflow.run(slump(j, 10, None, None, t_end=0.02))
    rows = []
    for k in range(rounds):
        for j in DEFAULTS_J if k % 2 == 0 else DEFAULTS_J[::-1]:
            row = dict(round=k + 1, J=j, per_height=per_height, **measure(slump(j, per_height, None, None)))
            rows.append(row)
            print(" ".join(f"{k}={v:.5g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    lines = [f"# The slump at its defaults, J = 10 to 1e6 (H/dx = {per_height}, one thread)", "",
             "`python benchmarks/implicit_viscosity.py --defaults`: the rounds alternate the order of J.", "",
             "| round | J | viscosity solver | pressure solver | steps | CG it./step | wall [s] | wall / J = 10's "
             "| height [m] | half-width [m] | status |", "|" + "---|" * 11]
    for r in rows:
        ref = next(q for q in rows if q["round"] == r["round"] and q["J"] == DEFAULTS_J[0])
        lines.append(f"| {r['round']} | {r['J']:g} | {r['viscosity_solver']} | {r['pressure_solver']} | {r['steps']:,} "
                     f"| {r['iterations_per_step']:.1f} | {r['wall_s']:.2f} | {r['wall_s'] / ref['wall_s']:.2f} "
                     f"| {r['height']:.5f} | {r['half_width']:.5f} | {r['status']} |")
    out = RESULTS / f"slump_defaults_by_j_{per_height}.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def report(rows: list[dict], path: Path) -> None:
    keys = list(rows[0])
    with path.with_suffix(".csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    lines = [f"# Implicit viscous step on stiff slumps (H/dx = {rows[0]['per_height']})", "",
             "| J | solver | factor | steps | CG it./step | wall [s] | speed-up vs 0.02 | vs 0.04 | height [m] | "
             "vs 0.02 | half-width [m] | vs 0.02 |", "|" + "---|" * 12]
    for j in sorted({r["J"] for r in rows}):
        by = {(r["solver"], r["factor"]): r for r in rows if r["J"] == j}
        ref, ref5 = by[("explicit", 0.02)], by[("explicit", 0.04)]
        for (solver, factor), r in by.items():
            lines.append(
                f"| {j:g} | {solver} | {factor:g} | {r['steps']:,} | {r['iterations_per_step']:.1f} | {r['wall_s']:.2f} "
                f"| {ref['wall_s'] / r['wall_s']:.1f}x | {ref5['wall_s'] / r['wall_s']:.1f}x | {r['height']:.5f} "
                f"| {100 * (r['height'] / ref['height'] - 1):+.2f} % | {r['half_width']:.5f} "
                f"| {100 * (r['half_width'] / ref['half_width'] - 1):+.2f} % |")
    lines += ["", "Wall time J = 1e4 over J = 10, same scene:", ""]
    for solver, factor in SOLVERS:
        w = {r["J"]: r["wall_s"] for r in rows if (r["solver"], r["factor"]) == (solver, factor)}
        lines.append(f"- {solver} (factor {factor:g}): {w[1e4] / w[10.0]:.1f}x")
    path.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def melting(out: Path, t_full: float, pressure: str = "wcsph") -> None:
    """The README's 3D melting run with a solid that stays solid (J_solid = 1e4): the
    explicit scheme for a step budget (its step is constant while the cold solid sets it,
    so its time to 0.02 s is the budget's wall time scaled by the steps it needs), the
    implicit step to 0.02 s, then to ``t_full``; both with the ``pressure`` solver (its name
    in the result files' names when it is not WCSPH). Implicit WCSPH has no explicit scheme
    (its pressure is solved in the implicit viscous step): no budget run, no speed-up."""
    base = dict(dim=3, shape="cylinder", dx=0.0041667, plate_length=0.2, J_solid=1e4, pressure_solver=pressure)
    lines = [f"# 3D melting, J_solid = 1e4, pressure solver {pressure}", ""]
    tag = "" if pressure == "wcsph" else f"_{pressure}"
    out = out.with_name(out.name + tag)

    def note(line):
        print(line, flush=True)
        lines.append(line)
        out.with_suffix(".md").write_text("\n".join(lines) + "\n")

    explicit = pressure != "implicit_wcsph"
    if explicit:
        budget = 200
        s = sphflow.scenes.melting(**base, t_end=0.02, max_steps=budget)
        t0 = time.perf_counter()
        try:
            sphflow.run(s, output=out.parent / f"melt3d_explicit{tag}.nc")
        except sphflow.SimulationError:
            pass
        wall = time.perf_counter() - t0
        ds = sphflow.open_run(out.parent / f"melt3d_explicit{tag}.nc")
        reached = float(ds.time.values[-1])
        per_step = wall / budget
        needed = budget * 0.02 / reached
        note(f"- explicit: {budget} steps to t = {reached:.3g} s in {wall:.0f} s (compilation included): "
             f"{needed:,.0f} steps and about {needed * per_step:,.0f} s to 0.02 s")
    for t_end in (0.02, t_full):
        s = sphflow.scenes.melting(**base, t_end=t_end, viscosity_solver="implicit")
        t0 = time.perf_counter()
        ds = sphflow.run(s, output=out.parent / f"melt3d_implicit{tag}_{t_end:g}.nc")
        wall = time.perf_counter() - t0
        a = ds.attrs
        note(f"- implicit to {t_end:g} s: {a['steps']:,} steps, {wall:.0f} s wall, "
             f"{a['implicit_viscous_iterations_per_step']:.1f} CG iterations per step, "
             f"{a['particles_fluid']:,} fluid + {a['particles_wall']:,} wall particles, threads {a['threads']}; "
             f"limits {a['steps_limited_by_sound']} sound / {a['steps_limited_by_thermal']} thermal / "
             f"{a['steps_limited_by_force']} force / {a['steps_limited_by_courant']} Courant"
             + (f"; {a['pressure_iterations_per_step']:.2f} pressure iterations per step" if pressure != "wcsph" else ""))
        if t_end == 0.02 and explicit:
            note(f"  speed-up to 0.02 s over the explicit estimate: {needed * per_step / wall:.0f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="H/dx = 10")
    ap.add_argument("--melting", type=float, nargs="?", const=0.5, default=None, metavar="T_END",
                    help="the 3D melting run instead, to T_END (default 0.5 s)")
    ap.add_argument("--defaults", action="store_true",
                    help="the slump at its defaults at J = 10, 1e4 and 1e6 (wall time against J = 10's)")
    ap.add_argument("--pressure", choices=("wcsph", "isph", "implicit_wcsph"), default="wcsph",
                    help="the melting run's pressure solver (default wcsph)")
    args = ap.parse_args()
    results = RESULTS / "quick" if args.quick else RESULTS
    results.mkdir(parents=True, exist_ok=True)
    if args.defaults:
        defaults_by_j(10 if args.quick else 20)
        return
    if args.melting is not None:
        melting(results / "implicit_melting", args.melting, args.pressure)
        return
    report(slumps(10 if args.quick else 20), results / "implicit_viscosity")


if __name__ == "__main__":
    main()
