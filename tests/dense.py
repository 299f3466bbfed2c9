"""Dense copies of the implicit viscous step's operator, for the tests and the benchmarks that
check or study it (small states only: one matrix-free product per column)."""

from __future__ import annotations

import numpy as np

from sphflow.fields import FLUID


def implicit_operator(sim, dt: float, dim: int = 2) -> np.ndarray:
    """``M B`` of :func:`sphflow.engine.implicit_viscosity._apply` at step ``dt`` (its pair coefficients
    as they stand) over the fluid rows' first ``dim`` velocity components, row by row in the
    order (row, component): symmetric exactly when ``B`` is in the mass inner product."""
    iv = sim.build.module("implicit_viscosity")
    st = sim.state
    fluid = np.flatnonzero(st.kind == FLUID)
    columns = []
    for i in fluid:
        for a in range(dim):
            x = np.zeros((st.n, 3))
            x[i, a] = 1.0
            bx = np.zeros_like(x)
            iv._apply(st, sim.neighbours, sim.physics, sim.viscous_solver, x, bx, dt)
            columns.append((bx * st.mass[:, None])[fluid][:, :dim].ravel())
    return np.array(columns).T
