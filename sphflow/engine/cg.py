"""The engine's one preconditioned conjugate-gradient loop (Hestenes & Stiefel 1952; Saad 2003,
algorithm 9.1), over an operator record whose type chooses, when the caller compiles, how it
applies ``A``, updates the iterate and decides it has converged::

    rz, done, measure = cg_start(op)                z = M^-1 r;  d = z
    while not done:
        dq = cg_apply(op)                           q = A d;  returns (d, q)
        alpha = rz / dq
        rz', done, measure = cg_update(op, alpha)   x += alpha d;  r -= alpha q;  z = M^-1 r
        cg_direction(op, rz' / rz)                  d = z + beta d

The operators register their overloads beside their own code: the implicit viscous step's
(:class:`sphflow.engine.implicit_viscosity.ViscousOperator`: the mass inner product, the rms
residual as the stop) and ISPH's Poisson operator
(:class:`sphflow.engine.pressure_solver.PoissonOperator`: the density errors the residual leaves).
A step along which ``A`` is not positive (``(d, A d) <= 0``: a breakdown) ends the loop with the
iterate kept.
"""

from __future__ import annotations

from ._jit import jit_inline


def cg_start(op):
    """``z = M^-1 r`` (``r`` the operator's initial residual), ``d = z``; (r . z, converged, measure)."""
    raise NotImplementedError("called from compiled code only")


def cg_apply(op):
    """``q = A d``; returns ``(d, q)`` in the operator's inner product."""
    raise NotImplementedError("called from compiled code only")


def cg_update(op, alpha):
    """``x += alpha d``, ``r -= alpha q``, ``z = M^-1 r``; (r . z, converged, measure)."""
    raise NotImplementedError("called from compiled code only")


def cg_direction(op, beta):
    """``d = z + beta d``."""
    raise NotImplementedError("called from compiled code only")


@jit_inline
def conjugate_gradients(op, max_iterations):
    """Preconditioned CG on ``op`` from its current iterate, at most ``max_iterations`` steps;
    returns (iterations, the operator's convergence measure at the end)."""
    rz, done, measure = cg_start(op)
    it = 0
    while not done and it < max_iterations:
        dq = cg_apply(op)
        if not dq > 0.0:
            break  # not positive definite along d (or a breakdown): keep the iterate
        rz_new, done, measure = cg_update(op, rz / dq)
        it += 1
        if done:
            break
        cg_direction(op, rz_new / rz if rz > 0.0 else 0.0)
        rz = rz_new
    return it, measure
