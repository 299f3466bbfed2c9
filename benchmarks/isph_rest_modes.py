"""ISPH's tank at rest: how fast a seeded perturbation grows, and where (issue 33 part 2).

    python benchmarks/isph_rest_modes.py            # every row, about a minute with a warm cache

A 0.06 m deep water tank, 0.02 m wide and periodic across (dx = 0.002, a floor of wall
particles, 300 fluid particles, one thread), its fluid positions moved by 1e-6 dx (normal,
seed 1) before the start. Each row gives the growth rate of the largest speed, fitted from
0.1 s to 0.35 s, in 1/s and in sqrt(g / dx); the height of the fastest particle at 0.35 s;
the CG iterations over the run; the largest speed at 0.5 s. A run that stays at rest has a
rate <= 0.

Also the lattice sum behind the floor mode: the curvature of sum_j W_ij for a particle whose
rows above are slid along the row, against the one for a row moved across (Wendland C2,
support 3 dx, the square lattice): the sum form's self term ``2 p_i sum_j V_j grad W_ij`` is the
gradient of such a sum, so a negative curvature is a negative stiffness ``p / rho0``-scaled.

Writes ``benchmarks/results/isph_rest_modes.md``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import sphflow
from sphflow.engine.arrays import FLUID
from sphflow.engine.kernels import WENDLAND_C2, kernel_shape
from sphflow.runner import Simulation

OUT = Path(__file__).resolve().parent / "results" / "isph_rest_modes.md"
DX = 0.002
TIGHT = {"pressure_tolerance": 1e-10, "pressure_max_error": 1e-9}
ROWS = [
    ("defaults", {}),
    ("a solve to 1e-10", TIGHT),
    ("a solve to 1e-10, force_dt_factor 0.03 (a 3x shorter step)", {**TIGHT, "force_dt_factor": 0.03}),
    ("a solve to 1e-10, artificial_viscosity 0.05", {**TIGHT, "artificial_viscosity": 0.05}),
    ("a solve to 1e-10, depth 0.02 m", {**TIGHT, "depth": 0.02}),
]


def periodic_tank(depth: float, width: float, **numerics) -> sphflow.Scenario:
    """The hydrostatic scene with its side walls taken off and the horizontal axis periodic."""
    s = sphflow.scenes.hydrostatic(depth=depth, width=width, dx=DX, t_end=0.5, threads=1,
                                   pressure_solver="isph", **numerics)
    d = s.model_dump()
    d["domain"]["lo"][0], d["domain"]["hi"][0] = 0.0, width
    d["domain"]["periodic"] = [True, False]
    d["walls"] = [w for w in d["walls"] if w["hi"][1] <= 0.0]
    for w in d["walls"]:
        w["lo"][0], w["hi"][0] = 0.0, width
    return type(s).model_validate(d)


def growth(settings: dict) -> dict:
    settings = dict(settings)
    depth = settings.pop("depth", 0.06)
    sim = Simulation(periodic_tank(depth, 0.02, **settings), start=False)
    st = sim.state
    fluid = st.kind == FLUID
    st.pos[fluid, :2] += 1e-6 * DX * np.random.default_rng(1).standard_normal((int(fluid.sum()), 2))
    sim.start()
    speeds, heights = {}, {}
    for t in (0.1, 0.35, 0.5):
        status, _ = sim.advance(t, 10**9)
        st = sim.state
        fluid = st.kind == FLUID
        speed = np.sqrt((st.vel[fluid] ** 2).sum(axis=1))
        speeds[t] = float(speed.max())
        heights[t] = float(st.pos[fluid][np.argmax(speed), 1])
        if status != 0:
            break
    rate = math.log(speeds[0.35] / speeds[0.1]) / 0.25 if 0.35 in speeds else math.nan
    return {"rate": rate, "height": heights.get(0.35, math.nan), "iterations": int(sim.log.pressure_iterations[0]),
            "v_end": speeds.get(0.5, math.nan), "depth": depth}


def row_sum_curvature() -> tuple[float, float]:
    """d2/ds2 of sum_j W_ij over the rows above (1-3) for a slide s along them and a move across,
    relative to the sum itself, per dx^2 (finite differences at 1e-2 dx)."""
    def total(sx: float, sy: float) -> float:
        return sum(kernel_shape(WENDLAND_C2, 2, math.hypot(k + sx, m + sy) / 3.0)
                   for m in range(1, 4) for k in range(-5, 6))
    e, d = total(0.0, 0.0), 1e-2
    along = (total(d, 0.0) + total(-d, 0.0) - 2 * e) / d**2 / e
    across = (total(0.0, d) + total(0.0, -d) - 2 * e) / d**2 / e
    return along, across


def main() -> None:
    unit = math.sqrt(9.81 / DX)
    lines = ["# ISPH's tank at rest: growth of a seeded perturbation (benchmarks/isph_rest_modes.py)", "",
             "0.06 m deep, 0.02 m wide, periodic across, dx = 0.002, positions moved by 1e-6 dx; one thread.", "",
             "| run | growth rate [1/s] | in sqrt(g/dx) | fastest particle at 0.35 s, y [m] | CG iterations | largest speed at 0.5 s [m/s] |",
             "|---|---|---|---|---|---|"]
    for name, settings in ROWS:
        r = growth(settings)
        lines.append(f"| {name} | {r['rate']:.1f} | {r['rate'] / unit:.2f} | {r['height']:.4f} of {r['depth']:g} | "
                     f"{r['iterations']} | {r['v_end']:.2e} |")
        print(lines[-1], flush=True)
    along, across = row_sum_curvature()
    lines += ["", f"Lattice sum (Wendland C2, support 3 dx, square lattice), curvature relative to the sum, per dx^2: "
              f"rows slid along {along:.2e}, moved across {across:.2e}.", ""]
    print(lines[-2])
    OUT.write_text("\n".join(lines))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
