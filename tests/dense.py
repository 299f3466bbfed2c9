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


def pcg_iterations(b_mat, rhs, preconditioner, tol=1e-6, limit=5000) -> int:
    """Preconditioned CG iterations on the symmetric ``b_mat`` from zero to ``tol`` of the right-hand
    side's norm; ``preconditioner`` a diagonal (a vector), per-row blocks or a function of the residual."""
    if callable(preconditioner):
        apply_p = preconditioner
    elif preconditioner.ndim == 1:
        def apply_p(r):
            return preconditioner * r
    else:
        def apply_p(r):
            return np.einsum("kab,kb->ka", preconditioner, r.reshape(len(preconditioner), -1)).ravel()
    x = np.zeros_like(rhs)
    r = rhs.copy()
    z = apply_p(r)
    p = z.copy()
    rz = r @ z
    stop = tol * np.linalg.norm(r)
    for it in range(1, limit):
        q = b_mat @ p
        alpha = rz / (p @ q)
        x += alpha * p
        r -= alpha * q
        if np.linalg.norm(r) < stop:
            return it
        z = apply_p(r)
        rz_new = r @ z
        p = z + rz_new / rz * p
        rz = rz_new
    return limit


def viscous_preconditioners(sim, h: float):
    """The implicit viscous step's Jacobi preconditioner and Jacobi plus the stiff rows' coarse level
    (:mod:`sphflow.engine.coarse`, the engine's own aggregates and ``E^-1``) at the Morris weight
    ``h = theta dt`` (the pair coefficients set before; no acoustic term), as functions of a residual of the 2D dense
    ``M B`` (:func:`implicit_operator`); and the coarse level's ``labels`` and ``E^-1``."""
    iv, coarse = sim.build.module("implicit_viscosity"), sim.build.module("coarse")
    st, nb, vs = sim.state, sim.neighbours, sim.viscous_solver
    iv._invert_diagonal(st.kind, h, vs.morris_diag, vs.mirror, vs.diag)
    labels = np.empty(st.n, np.int64)
    inverse = coarse.coarse_space(st.kind, st.mass, nb.cell_of, sim.grid.ncell, nb.nbr, nb.nbr_n, nb.pair_c,
                                  vs.morris_diag, vs.mirror, h, 0.0, labels)
    fluid = np.flatnonzero(st.kind == FLUID)
    mass = np.repeat(st.mass[fluid], 2)

    def jacobi(r):
        return np.repeat(vs.diag[fluid], 2) / mass * r

    def two_level(r):
        res = np.zeros((st.n, 3))
        res[fluid, :2] = (r / mass).reshape(-1, 2)  # M^-1 r: the engine's residual
        z = vs.diag[:, None] * res
        coarse.coarse_correct(st.mass, labels, inverse, res, z)
        return z[fluid, :2].ravel()

    return jacobi, two_level, labels, inverse
