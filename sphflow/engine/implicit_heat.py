"""Implicit conduction: backward Euler on the heat model's operator, by conjugate gradients, so that
heat no longer sets the time step (``numerics.heat_solver = "implicit"``).

The explicit rates (:func:`sphflow.engine.forces.heat_rates`, Brookshaw 1985 / Cleary & Monaghan
1999) times the particle volume ``V_i = m_i / rho_i``, with ``T`` at the end of the step::

    m_i c_p (T_i - T_i(t)) / dt = sum_{j fluid} w_ij (T_j - T_i) + sum_{j fixed wall} w_ij (Tg_j - T_i)
                                  + a_i (T_a - T_i),
    w_ij = 2 k V_i V_j |F_ij|,   a_i = 2 h_a |grad c_i| V_i   (the ambient exchange at the free surface)

``w_ij = w_ji``, so the system ``A T = b`` with ``A_ii = m_i c_p / dt + a_i + sum_j w_ij`` and
``A_ij = -w_ij`` is symmetric, diagonally dominant with positive diagonal: positive definite and
an M-matrix (no new extremum: the explicit step's rate limiter is not needed). The fixed walls'
ghost temperatures ``Tg`` are held at their fit to ``T(t)`` (:func:`sphflow.engine.boundary.wall_ghost_velocity`);
adiabatic walls take no part. Jacobi-preconditioned CG from ``T(t)``, stopped when the rms of the
Jacobi-scaled residual (a temperature) is below ``tolerance`` [K]. The step is under the same
time-error control as the implicit viscous step's (:func:`implicit_conduct`): without it, a disc
cooling at the sound step (two steps a frame) decayed 19 % slower than its first mode.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from numba import types
from numba.extending import overload

from ._jit import pjit, prange
from .arrays import FLUID
from .cg import cg_apply, cg_direction, cg_start, cg_update, conjugate_gradients
from .forces import minimum_image
from .implicit_viscosity import controlled_step
from .state import ImplicitHeatModel
from .status import LIMIT_TIME_ERROR


@pjit
def _heat_system(ps, grid, nb, heat, dt, own, diag, b):
    """Per fluid row: ``own_i = m_i c_p / dt + a_i + sum_{fixed walls} w_ij`` (the diagonal's part
    that couples to no unknown), the Jacobi diagonal ``own_i + sum_{fluid} w_ij`` and the right-hand
    side ``m_i c_p T_i(t) / dt + a_i T_a + sum_{fixed walls} w_ij Tg_j``; 0 on other rows."""
    pos = ps.pos
    rho = ps.rho
    mass = ps.mass
    kind = ps.kind
    temp = ps.temp
    tghost = ps.tghost
    fixed_temp = ps.fixed_temp
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    k2 = 2.0 * heat.conductivity
    cp = heat.heat_capacity
    t_amb = heat.ambient_temperature
    h_amb = heat.ambient_exchange
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    inv_dt = 1.0 / dt
    for i in prange(pos.shape[0]):
        if kind[i] != FLUID:
            own[i] = 0.0
            diag[i] = 0.0
            b[i] = 0.0
            continue
        vi = mass[i] / rho[i]
        c = mass[i] * cp * inv_dt
        o = c
        rhs = c * temp[i]
        coupled = 0.0
        cgx = 0.0
        cgy = 0.0
        cgz = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            vf = mass[j] / rho[j] * nbr_f[i, k]  # V_j F_ij (< 0)
            w = -k2 * vi * vf
            if kind[j] == FLUID:
                coupled += w
            elif fixed_temp[j] != 0:
                o += w
                rhs += w * tghost[j]
            if h_amb > 0.0:
                rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                           px, py, pz, lx, ly, lz)
                cgx += vf * rx
                cgy += vf * ry
                cgz += vf * rz
        if h_amb > 0.0:
            a = 2.0 * h_amb * math.sqrt(cgx * cgx + cgy * cgy + cgz * cgz) * vi
            o += a
            rhs += a * t_amb
        own[i] = o
        diag[i] = o + coupled
        b[i] = rhs


@pjit
def _heat_product(ps, nb, k2, own, x, out):
    """``out = A x`` on fluid rows (0 elsewhere; ``x`` is read on fluid rows only); returns ``x . A x``."""
    rho = ps.rho
    mass = ps.mass
    kind = ps.kind
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    s = 0.0
    for i in prange(x.shape[0]):
        if kind[i] != FLUID:
            out[i] = 0.0
            continue
        vi = mass[i] / rho[i]
        xi = x[i]
        acc = own[i] * xi
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            if kind[j] == FLUID:
                acc -= k2 * vi * mass[j] / rho[j] * nbr_f[i, k] * (xi - x[j])
        out[i] = acc
        s += xi * acc
    return s


@pjit
def _heat_update(alpha, kind, diag, d, q, x, r, z):
    """``x += alpha d``, ``r -= alpha q``, ``z = r / diag`` on fluid rows; returns (``r . z``, ``z . z``)."""
    rz = 0.0
    zz = 0.0
    for i in prange(x.shape[0]):
        if kind[i] != FLUID:
            continue
        x[i] += alpha * d[i]
        ri = r[i] - alpha * q[i]
        r[i] = ri
        zi = ri / diag[i]
        z[i] = zi
        rz += ri * zi
        zz += zi * zi
    return rz, zz


@pjit
def _heat_direction(beta, kind, z, d):
    for i in prange(d.shape[0]):
        d[i] = z[i] + beta * d[i] if kind[i] == FLUID else 0.0


class HeatOperator(NamedTuple):
    """The implicit conduction system ``A T = b`` for :func:`sphflow.engine.cg.conjugate_gradients`."""

    ps: object
    nb: object
    k2: float  # 2 k
    own: object
    diag: object
    b: object
    x: object  # the temperature, solved in place (fluid rows)
    r: object
    z: object
    d: object
    q: object
    target: float  # rms of z [K] to stop at
    count: float  # fluid rows


def _is_heat_operator(op) -> bool:
    return isinstance(op, types.BaseNamedTuple) and op.instance_class is HeatOperator


@overload(cg_start)
def _heat_start(op):
    if not _is_heat_operator(op):
        return None

    def start(op):
        # q holds A x: r = b - A x, z = r / diag
        kind = op.ps.kind
        for i in range(op.r.shape[0]):
            op.r[i] = op.b[i] - op.q[i] if kind[i] == FLUID else 0.0
            op.d[i] = 0.0
            op.q[i] = 0.0
        rz, zz = _heat_update(0.0, kind, op.diag, op.d, op.q, op.x, op.r, op.z)
        _heat_direction(0.0, kind, op.z, op.d)
        error = math.sqrt(zz / op.count)
        return rz, error <= op.target, error
    return start


@overload(cg_apply)
def _heat_apply(op):
    if not _is_heat_operator(op):
        return None

    def apply(op):
        return _heat_product(op.ps, op.nb, op.k2, op.own, op.d, op.q)
    return apply


@overload(cg_update)
def _heat_cg_update(op, alpha):
    if not _is_heat_operator(op):
        return None

    def update(op, alpha):
        rz, zz = _heat_update(alpha, op.ps.kind, op.diag, op.d, op.q, op.x, op.r, op.z)
        error = math.sqrt(zz / op.count)
        return rz, error <= op.target, error
    return update


@overload(cg_direction)
def _heat_cg_direction(op, beta):
    if not _is_heat_operator(op):
        return None

    def direction(op, beta):
        _heat_direction(beta, op.ps.kind, op.z, op.d)
    return direction


@pjit
def _rate_change(kind, temp, x, temp_rate, inv_dt, valid):
    """``rate_i = (x_i - T_i(t)) / dt`` into ``temp_rate`` on fluid rows; returns the sum over them of
    ``(rate_i - rate_i(last step))^2`` (0 unless ``valid``) and their count."""
    s = 0.0
    count = 0
    for i in prange(kind.shape[0]):
        if kind[i] != FLUID:
            continue
        rate = (x[i] - temp[i]) * inv_dt
        if valid:
            d = rate - temp_rate[i]
            s += d * d
        temp_rate[i] = rate
        count += 1
    return s, count


def heat_error_limit(heat, dt, limit):
    """``(dt, limit)`` shortened to the step implicit conduction's time-error estimate allows (limit
    ``time_error``); unchanged for the other heat records."""
    raise NotImplementedError("called from compiled code only")


@overload(heat_error_limit)
def _heat_error_limit_for(heat, dt, limit):
    if not (isinstance(heat, types.BaseNamedTuple) and heat.instance_class is ImplicitHeatModel):
        def unchanged(heat, dt, limit):
            return dt, limit
        return unchanged

    def limited(heat, dt, limit):
        if heat.error_dt[0] < dt:
            return heat.error_dt[0], LIMIT_TIME_ERROR
        return dt, limit
    return limited


def implicit_conduct(heat, ps, grid, nb, dt):
    """Backward Euler on the conduction over ``dt`` (module docstring), in place in ``ps.temp`` on fluid
    rows (compiled where :func:`sphflow.engine.integrator.heat_step`'s overload takes it); ``dt = 0`` (a run's start) changes nothing. Counts the solve and its iterations in
    ``heat.counts`` and keeps the largest rms residual reached in ``heat.residual``."""
    if dt <= 0.0:
        return
    kind = ps.kind
    temp = ps.temp
    x = heat.x
    fluid = 0
    for i in range(kind.shape[0]):
        x[i] = temp[i] if kind[i] == FLUID else 0.0
        fluid += kind[i] == FLUID
    _heat_system(ps, grid, nb, heat, dt, heat.own, heat.diag, heat.b)
    k2 = 2.0 * heat.conductivity
    _heat_product(ps, nb, k2, heat.own, x, heat.q)
    op = HeatOperator(ps, nb, k2, heat.own, heat.diag, heat.b, x, heat.r, heat.z, heat.d, heat.q, heat.tolerance,
                      float(max(fluid, 1)))
    iterations, error = conjugate_gradients(op, heat.max_iterations)
    heat.counts[0] += 1
    heat.counts[1] += iterations
    heat.residual[0] = max(heat.residual[0], error)
    # backward Euler's local error dt / 2 |dT/dt(t + dt) - dT/dt(t)| (as the implicit viscous step's,
    # sphflow.engine.implicit_viscosity._control_time_error), its rms over the fluid against the
    # tolerance: the next step; the first from the explicit thermal limit the runner starts it at
    valid = heat.counts[0] > 1  # a solve before this one (every step of such a run solves once)
    s, count = _rate_change(kind, temp, x, ps.temp_rate, 1.0 / dt, valid)
    if valid:
        error = 0.5 * dt * math.sqrt(s / max(count, 1)) / heat.time_tolerance
        heat.error_dt[0] = controlled_step(dt, error, heat.error_dt[0])
    for i in range(kind.shape[0]):
        if kind[i] == FLUID:
            temp[i] = x[i]
