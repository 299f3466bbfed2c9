"""Preconditioners for implicit WCSPH's solve, on dense copies of the engine's operator.

    .venv/bin/python benchmarks/implicit_preconditioner.py   # about 5 min, two threads
    .venv/bin/python benchmarks/implicit_preconditioner.py --coarse  # the viscous coarse level, about 1 min

The operator ``B`` of :mod:`sphflow.engine.implicit_viscosity` (the viscous terms and, with
``pressure_solver = "implicit_wcsph"``, the grad-div term ``dt w D^T M D``) is built column by
column from the engine's matrix-free product (``_apply``) on a small state taken mid-run, at
the run's step and at multiples of it. Preconditioned CG in the mass inner product from a
random right-hand side to 1e-6 of its norm, with the diagonal preconditioners
``1 / (1 + dt d_i + s_i)``:

* ``row``: ``s_i`` the row's own acoustic diagonal (the engine's until 2026-12-23);
* ``mean``: ``s_i`` the acoustic diagonal's mean over the fluid rows (the engine's now);
* ``viscous``: ``s_i = 0`` (the viscous Jacobi alone);
* ``none``: no preconditioner;
* ``block``: the inverse of each row's ``dim x dim`` diagonal block of ``B``.

Cases: the peers' dam break made small (0.3 m x 0.6 m column, dx = 0.02, at 0.1 s, steps at
``c0 dt / h`` = 1, 2, 4), the J = 1e3 slump of tests/test_implicit_wcsph.py at H/dx 16 (at
0.1 s, the benchmark run's mean step x 0.5, 1, 2) and the 3D melting run at dx = 0.0125
(J_solid = 1e4, at 3 ms, its step x 1, 3). Results to results/implicit_preconditioner.md.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

import sphflow

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from dense import implicit_operator, pcg_iterations as pcg, viscous_preconditioners  # noqa: E402 - the tests' dense copies
from sphflow.fields import FLUID
from sphflow.runner import Simulation

OUT = Path(__file__).resolve().parent / "results" / "implicit_preconditioner.md"
IMPLICIT = {"pressure_solver": "implicit_wcsph", "viscosity_solver": "implicit", "threads": 2}


def cases():
    yield "dam break (0.3 x 0.6 m, dx 0.02)", sphflow.scenes.dam_break(
        column_width=0.3, column_height=0.6, tank_length=1.2, dx=0.02, t_end=0.1, **IMPLICIT), 0.1, "c0", (1.0, 2.0, 4.0)
    h = 0.1
    gamma = math.sqrt(9.81 / h)
    tau0 = 0.1 * 1000.0 * 9.81 * h
    law = {"model": "mendes_dutra", "J": 1e3, "n": 0.5, "shear_rate_scale": gamma, "viscosity_scale": tau0 / gamma}
    yield "J = 1e3 slump (H/dx 16)", sphflow.scenes.slump(
        column_width=h, column_height=h, dx=h / 16, rheology=law, t_end=0.6, **IMPLICIT), 0.1, 0.6 / 64, (0.5, 1.0, 2.0)
    yield "3D melting (J_solid 1e4, dx 0.0125)", sphflow.scenes.melting(
        dim=3, shape="cylinder", dx=0.0125, plate_length=0.2, J_solid=1e4, t_end=0.5, **IMPLICIT), 0.003, "run", (1.0, 3.0)


def coarse_cases():
    """The 2D melting's cold solid (J_solid = 1e4) at ISPH's step, mid-run (5 ms), 20 and 40 across."""
    for across in (20, 40):
        yield f"2D melting, J_solid 1e4, {across} across (ISPH's step)", sphflow.scenes.melting(
            J_solid=1e4, dx=0.1 / across, t_end=0.5, viscosity_solver="implicit", pressure_solver="isph", threads=1)


def coarse_main() -> None:
    """Jacobi against Jacobi plus the stiff rows' coarse level (sphflow.engine.coarse), the engine's
    own aggregates and coarse inverse applied to the dense ``M B``."""
    lines = ["# The implicit viscous step's coarse level: PCG iterations on dense operators", "",
             "`benchmarks/implicit_preconditioner.py --coarse`: to 1e-6 of a random right-hand side's norm.", "",
             "| case | fluid rows | stiff rows | aggregates | largest h (d + mirror) | Jacobi | Jacobi + coarse |",
             "|---|---|---|---|---|---|---|"]
    for name, scene in coarse_cases():
        sim = Simulation(scene)
        iv = sim.build.module("implicit_viscosity")
        sim.advance(0.005, 100000)
        st, vs, nb = sim.state, sim.viscous_solver, sim.neighbours
        dt = float(sim.log.dt[0])
        h = float(vs.theta_step[0]) * dt
        iv._pair_coefficients(st, sim.grid, nb, sim.physics, vs)
        jacobi, two_level, labels, inverse = viscous_preconditioners(sim, h)
        fluid = np.flatnonzero(st.kind == FLUID)
        b_mat = implicit_operator(sim, dt, 2)
        b_mat = 0.5 * (b_mat + b_mat.T)
        rhs = b_mat @ np.random.default_rng(0).standard_normal(b_mat.shape[0])
        stiffness = h * (vs.morris_diag[fluid] + vs.mirror[fluid])
        row = (f"| {name} | {len(fluid)} | {int((labels >= 0).sum())} | {inverse.shape[0]} | {stiffness.max():.0f} | "
               f"{pcg(b_mat, rhs, jacobi)} | {pcg(b_mat, rhs, two_level)} |")
        print(row, flush=True)
        lines.append(row)
    (OUT.parent / "implicit_coarse_level.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    lines = ["# Implicit WCSPH's preconditioner: PCG iterations on dense operators", "",
             "`benchmarks/implicit_preconditioner.py`: to 1e-6 of a random right-hand side's norm.", "",
             "| case | rows | c0 dt / h | row | mean (kept) | viscous | none | block |", "|---|---|---|---|---|---|---|---|"]
    for name, scene, t_mid, step, factors in cases():
        sim = Simulation(scene)
        iv = sim.build.module("implicit_viscosity")  # the build the run steps with
        sim.advance(t_mid, 100000)
        st, vs, phys = sim.state, sim.viscous_solver, sim.physics
        dim = phys.dim
        fluid = np.flatnonzero(st.kind == FLUID)
        mass = np.repeat(st.mass[fluid], dim)
        for f in factors:
            dt = f * (phys.h / phys.c0 if step == "c0" else float(sim.log.dt[0]) if step == "run" else step)
            vs.theta_step[0] = 1.0
            vs.acoustic[0] = phys.c0**2 * dt / phys.rho0**2
            iv._pair_coefficients(st, sim.grid, sim.neighbours, phys, vs)
            b_mat = implicit_operator(sim, dt, dim)
            viscous = dt * (vs.morris_diag[fluid] + vs.mirror[fluid])
            acoustic = dt * vs.acoustic[0] * vs.acoustic_diag[fluid]
            rhs = b_mat @ np.random.default_rng(0).standard_normal(b_mat.shape[0])
            shift = dt * vs.acoustic[0] * vs.acoustic[1]  # the engine's own (_acoustic_coefficients)
            diagonal = {"row": 1 / (1 + viscous + acoustic), "mean": 1 / (1 + viscous + shift),
                        "viscous": 1 / (1 + viscous), "none": np.ones_like(viscous)}
            counts = {k: pcg(b_mat, rhs, np.repeat(v, dim) / mass) for k, v in diagonal.items()}
            counts["block"] = pcg(b_mat, rhs, np.linalg.inv(np.array(
                [b_mat[dim * k:dim * k + dim, dim * k:dim * k + dim] for k in range(len(fluid))])))
            row = (f"| {name} | {len(fluid)} | {phys.c0 * dt / phys.h:.2f} | "
                   + " | ".join(str(counts[k]) for k in ("row", "mean", "viscous", "none", "block")) + " |")
            print(row, flush=True)
            lines.append(row)
    OUT.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    coarse_main() if "--coarse" in sys.argv[1:] else main()
