"""Implicit viscous step: the viscous force by a theta scheme or TR-BDF2, matrix-free over the
neighbour lists pass A builds (in the spirit of Weiler, Koschier, Brand & Bender 2018,
"A physically consistent implicit viscosity solver for SPH fluids", Comput. Graph.
Forum 37, and Peer, Ihmsen, Cornelis & Teschner 2015).

With the viscous acceleration of the default scheme (:mod:`sphflow.engine.forces`)::

    a_i(v) = sum_j m_j (eta_i + eta_j) / (rho_i rho_j) |F_ij| (v_j - v_i)         Morris laminar term
           + sum_j m_j / (rho_i rho_j) F_ij (T_i + T_j) r_ij,   T = eta (grad v)^T  nested divergence
    (grad v)_i = sum_k V_k (v_k - v_i) (x) F_ik r_ik

the step after the non-viscous kicks (``v*``) solves for the new velocity, with the
Morris term by the theta scheme and the nested term by backward Euler::

    (M + dt K) v = M v* + dt M ((1 - theta) a_morris(v(t)) + c)
    K v = -M (theta a_morris + a_nested)(v) over the fluid unknowns,  c = (theta a_morris + a_nested)(0)

The Morris term's theta is chosen per step: the smallest, from ``implicit_theta`` (0.5
for constant viscosity), for which the stiffest mode shrinks by at least half a step
(it rings, with a negative ratio), ``(1 - (1 - theta) x) / (1 + theta x) >= -1/2`` with
``x = dt lam_max``, ``lam_max`` the lattice eigenvalue over the diagonal (1.28 for
Wendland C2 at h = 3 dx in 2D) times the largest diagonal: Crank-Nicolson where the step
is mild (the Poiseuille start-up within the explicit error at every frame, 5x longer
steps, x = 5.5), up to 2/3 where it is stiff (a fixed 0.55 left a slow Couette start-up at
40x the viscous step 1.7 % off; backward Euler is 4x the explicit error early in the
Poiseuille start-up); where the step is far from stiff (``x`` below ``EXPLICIT_STIFFNESS``,
0.01: water at a flow-set step) theta is 0, the Morris term explicit and out of the CG products.
With the nested term (a shear-dependent law) theta < 1 rang: a
Mendes-Dutra channel grew a transverse velocity of 10-15 % of the flow, with theta < 1
on both terms or on the Morris term alone; so the runner takes theta = 1 there.
With constant viscosity the default is TR-BDF2 instead (Bank, Coughran, Fichtner,
Grosse, Rose & Smith 1985; Hosea & Shampine 1996), :func:`implicit_viscous_step`:
second order in every mode and L-stable, at two solves a step with one operator. The
theta scheme's stiff steps take theta near 2/3 and theta applies to every mode, so the
slow ones lose Crank-Nicolson's second order: a slow Couette start-up at 40x the explicit
viscous step was 1.8-3.6x the explicit error at dt -> 0 at every frame, TR-BDF2 0.88-1.04x
(with the ghosts refitted once, below: with them held, its first frame was 4.8x). On a
J = 1e4 slump it took 8.6 CG iterations a step against backward Euler's 3.3, for a
deposit 0.02 % apart, so shear-dependent laws keep the theta scheme.
``c`` holds the walls (their ghost velocities in both terms, their ``T`` from pass A),
held at their fit to ``v(t)`` during the solve, and every fluid row with wall neighbours
takes a per-pair mirror (Morris et al. 1997, ``x_w = g_w - (d_w / d_i) (x_i - v_i(t))``,
a diagonal term) that follows the fluid inside the step. The held ghosts alone are an
explicit term: they blew a slow Couette start-up up at 40x the viscous step, and where
they were kept on rows coupled weakly to the walls (rate x dt <= 2, the rule before)
a slow Couette at 10 across sat 21 % off at 1 s (its row by the moving wall at 0.56 U
for 0.95 U) and Poiseuille at 40 across with the kernel correction grew a velocity 27x
the flow's by 1 s, both reported as succeeded; with the mirror on every row they are
2.8e-6 and 1.3e-6 at 1 s. Both terms are symmetric in the mass-weighted inner
product: the Morris pair coefficient is symmetric in ``i, j``, and the symmetric-form
divergence ``(T_i + T_j)`` is minus the adjoint of the difference gradient, so the nested
term is ``-sum_i V_i eta_i tr(G_i(w) G_i(v))``. Conjugate gradients therefore run in the
``M`` inner product on ``B v = v - dt (theta a_morris + a_nested)_lin(v)``, Jacobi-
preconditioned with the Morris diagonal (the walls' mirror in it) plus a coarse level on the stiff
rows (:mod:`sphflow.engine.coarse`: an exact solve on piecewise-constant velocities over each
block of neighbour cells' stiff rows), warm-started from the
velocities at the start of the last three steps extrapolated to the end of this one
(:func:`_extrapolate`: a quarter of the iterations of ``v(t)`` on a stiff slump). The
operator's pair coefficients are computed once per solve (:func:`_pair_coefficients`),
so a product is two passes of multiply-adds over the neighbour lists. The stopping test
is on a force scale, not on ``|v|`` (near zero in a plug): the mass-weighted rms of the
residual, divided by ``dt``, below ``tolerance * force_scale``.

The viscosity is lagged one step: pass A takes ``eta(|D|)``, the ghost velocities and
the wall ``T`` at the velocity before the step (one linear solve per step; at the
half-step velocity, which in this splitting lacks the viscous half-kicks, a J = 1e3
slump deposit came out 3 % off the explicit run). With ``picard_iterations > 1`` the law is iterated: ``|D|`` and ``eta``
of fluid rows are recomputed from the new velocity (at each particle's temperature with
a temperature-dependent law) and the system solved again, until the largest relative
change of ``eta`` falls below ``picard_tolerance`` (implicit WCSPH's default: two solves at the
steps the flow sets, one at a much shorter thermal step, :data:`PICARD_SHORT_STEP`). With ``wall_passes > 1`` the walls'
ghost velocities are refitted to the new fluid velocities and the system solved again
(an outer correction: the ghost fit is linear in the fluid velocities but not symmetric,
so it is not put into the operator); two passes are the default with TR-BDF2, where the
ghosts' lag of one step was the largest error left (Couette start-up, first frames).

With ``pressure_solver = "implicit_wcsph"`` (:mod:`sphflow.engine.pressure_solver`) the operator
gains the acoustic term, the pressure change ``c0^2 dt D(v)`` of backward Euler on WCSPH's
equation of state and continuity density, with ``w = c0^2 dt / rho0^2``::

    a_acoustic(v) = -w G D(v),   <y, -dt a_acoustic(x)>_M = dt w sum_k m_k D_k(y) D_k(x)
    D_i(v) = sum_j m_j (v_i - v_j) . grad_i W_ij          fluid row i (fluid and wall j, v_w = u_w)
    D_w(v) = sum_i m_i ((v_i - u_w) . n_w) (n_w . grad_i W_iw)
                                                          wall row w (its fluid neighbours i; n_w
                                                          the unit normal of its wall surface)
    (G q)_i = sum_j m_j (q_i + q_j) grad_i W_ij

(a grad-div term: symmetric, positive semi-definite; ``k`` runs over fluid and wall rows, so a
wall's pressure is Adami's ``p_w(t)`` plus its own change ``c0^2 dt D_w``, and ``D_i`` is WCSPH's
continuity rate); its affine part carries ``p(t)`` of both, its Jacobi diagonal joins the
preconditioner's. A wall's change takes only the motion along its normal (fluid sliding past a
wall does not compress it), and only where the fluid's predicted motion keeps the wall's pressure
above zero (:func:`_implicit_walls`; fluid leaving a wall is not held back): the other walls,
and those with no surface in reach, keep Adami's ``p_w(t)`` for the step. With the whole
``(v_i - u_w) . grad W`` on every wall the dam break's column stayed on its back wall
(docs/benchmarks/pressure_solvers.md). The theta
scheme only (backward Euler for the acoustic term over the whole step).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import types
from numba.extending import overload

from ._jit import jit, jit_inline, pjit, prange
from .boundary import wall_ghost_velocity
from .cg import cg_apply, cg_direction, cg_start, cg_update, conjugate_gradients
from .coarse import coarse_correct, coarse_space
from .forces import (MORRIS_FULL, corrected_gradient, deformation_intensity, minimum_image,
                            nested_viscosity_share, pair_correction, pair_viscosity, quadratic_row_gradient)
from .arrays import FLUID
from .rheology import viscosity_at
from .state import AcousticViscousSolver, NoViscousSolver
from .status import LIMIT_TIME_ERROR


@jit
def _row_gradient(i, nbr, nbr_n, pair_w, x, three_d, corrected, kcorr):
    """``(grad x)_i = sum_j (x_j - x_i) (x) w_ij`` over a fluid row's neighbour list, with the
    pair weights ``w_ij = V_j F_ij r_ij`` of :func:`_pair_coefficients` (times ``B_i`` with
    the kernel correction, as in pass A), as (d/dx, d/dy, d/dz of x_0, then of x_1, then
    of x_2). In 2D the z parts (zero) are left out: half the multiply-adds."""
    gxx = 0.0
    gxy = 0.0
    gxz = 0.0
    gyx = 0.0
    gyy = 0.0
    gyz = 0.0
    gzx = 0.0
    gzy = 0.0
    gzz = 0.0
    if three_d:
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            du = x[j, 0] - x[i, 0]
            dv = x[j, 1] - x[i, 1]
            dw = x[j, 2] - x[i, 2]
            wx = pair_w[i, k, 0]
            wy = pair_w[i, k, 1]
            wz = pair_w[i, k, 2]
            gxx += du * wx
            gxy += du * wy
            gxz += du * wz
            gyx += dv * wx
            gyy += dv * wy
            gyz += dv * wz
            gzx += dw * wx
            gzy += dw * wy
            gzz += dw * wz
    else:
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            du = x[j, 0] - x[i, 0]
            dv = x[j, 1] - x[i, 1]
            wx = pair_w[i, k, 0]
            wy = pair_w[i, k, 1]
            gxx += du * wx
            gxy += du * wy
            gyx += dv * wx
            gyy += dv * wy
    if corrected:
        return corrected_gradient(gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz, kcorr, i)
    return gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz


# the walls in the operator's product (_pair_product): held at zero (the homogeneous
# operator of the solve), at their ghost velocities, or by the per-pair mirror
WALLS_ZERO = 0
WALLS_GIVEN = 1
WALLS_MIRROR = 2
_MIRROR_CAP = 2.0
# the stiffest mode's largest amplitude ratio per step allowed to the theta scheme (it
# rings with a negative ratio): theta = 2/3 at infinite stiffness
RINGING = 0.5
# below this stiffness (x = dt lam of the stiffest Morris mode) the Morris term is taken
# explicitly (theta = 0): forward Euler's amplitude ratio 1 - x is within x^2 / 2 of the exact
# exp(-x), 5e-5 at 0.01, and the CG products skip its pairs (water in a dam break: x ~ 1e-5;
# standalone copies of the 2D product on a 6,818-row dam-break state, one thread: 0.38 ->
# 0.21-0.27 ms; the peers' dam break at h = 2 dx end to end: -15 to -17 %)
EXPLICIT_STIFFNESS = 0.01
# a solve left with its residual above this many times the tolerance has failed (the CG
# broke down, the operator not positive definite along a direction, or ran out of
# iterations far from the answer) and stops the run: the broken J = 1e4 slump solve of
# d89ce52 was left at 5.9e6 times its tolerance and the run went on to blow up
FAILED_RESIDUAL = 1e3
# implicit WCSPH's default Picard iteration: the second solve only where the step is at least
# this share of the flow's own (the Courant and force limits). The viscosity's lag is over one
# step, so a step set shorter by the heat model's thermal limit makes one solve enough: the 3D
# melting (thermal steps, 1/14 of the force step at |a| = g) to 0.02 s changed its top by 0.03 % with
# a second solve at 2-5x the CG iterations, while every step of a J = 1e3 slump is force-limited
# (its deposit 1.2-1.5 % off WCSPH's with one solve, 0.1-1.2 % with two)
PICARD_SHORT_STEP = 0.25


@jit
def _mirror_ratio(rx, ry, rz, sx, sy, sz):
    """``beta = d_w / d_i`` of a fluid-wall pair (Morris et al. 1997): the wall particle's
    distance to its surface over the fluid particle's (``r = x_i - x_w``, ``s`` the
    wall's offset to its surface point), capped at 2; 0 for a wall with no surface."""
    d_w = math.sqrt(sx * sx + sy * sy + sz * sz)
    if d_w == 0.0:
        return 0.0
    d_i = ((rx - sx) * sx + (ry - sy) * sy + (rz - sz) * sz) / d_w
    if d_i * _MIRROR_CAP <= d_w:
        return _MIRROR_CAP
    return d_w / d_i


@pjit
def _viscous_coefficients(ps, grid, nb, phys, vs):
    """The homogeneous operator's pair coefficients, once per solve (again after a Picard
    update has changed ``eta``), so that each conjugate-gradient product is two passes of
    multiply-adds over the neighbour lists (2.1x faster than summing the pairs from the
    positions, which also took a square root per pair for the geometric mean):

    - ``nb.pair_c``: the Morris coefficient ``c_ij = m_j eta_ij |F_ij| s_ij / (rho_i rho_j)``
      (``eta_ij`` the pair viscosity, ``s_ij`` the kernel correction's factor, 1 without it);
    - ``nb.pair_g``: the nested divergence's pair vector ``m_j F_ij r_ij / (rho_i rho_j)``
      (with the correction, ``T_j B_j`` multiplies it: :func:`_transposed_gradient`);
    - ``nb.pair_w``: the velocity gradient's weight ``V_j F_ij r_ij`` (``B_i`` after the sum);
    - per fluid row: ``vs.morris_diag`` ``d_i = sum_j c_ij`` (walls included), ``vs.mirror``
      the walls' mirror ``sum_w c_iw beta_iw`` (:func:`_mirror_ratio`) and ``vs.nested_sum``
      ``sum_j`` of the pair vectors (the ``T_i`` half of ``(T_i + T_j)``).

    Returns ``max_i d_i`` (half a bound on the Morris operator's largest eigenvalue, by
    Gershgorin)."""
    # the record's arrays are taken out here, not per pair: a per-pair helper handed the
    # whole record made the Morris-diagonal pass 50x slower (288 against 4.6 us, 280 particles)
    pos = ps.pos
    rho = ps.rho
    mass = ps.mass
    eta = ps.eta
    kind = ps.kind
    kcorr = ps.kernel_correction
    to_surface = ps.to_surface
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    pair_c = nb.pair_c
    pair_g = nb.pair_g
    pair_w = nb.pair_w
    diag = vs.morris_diag
    mirror = vs.mirror
    nested_sum = vs.nested_sum
    mean = phys.viscosity_mean
    pair_corrected = phys.pair_corrected
    periodic = grid.periodic
    length = grid.length
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    largest = 0.0
    for i in prange(rho.shape[0]):
        if kind[i] != FLUID:
            diag[i] = 0.0
            mirror[i] = 0.0
            for a in range(3):
                nested_sum[i, a] = 0.0
            continue
        inv_rhoi = 1.0 / rho[i]
        d = 0.0
        m = 0.0
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                       px, py, pz, lx, ly, lz)
            vf = mass[j] / rho[j] * nbr_f[i, k]
            pair_w[i, k, 0] = vf * rx
            pair_w[i, k, 1] = vf * ry
            pair_w[i, k, 2] = vf * rz
            fs = vf * inv_rhoi
            c = -fs * pair_viscosity(mean, eta[i], eta[j])
            if pair_corrected:
                c *= pair_correction(kcorr, i, j, kind[j] == FLUID, rx, ry, rz)[3]
            pair_c[i, k] = c
            # plain: the correction of the nested divergence is in T_j B_j (_transposed_gradient)
            gx = fs * rx
            gy = fs * ry
            gz = fs * rz
            pair_g[i, k, 0] = gx
            pair_g[i, k, 1] = gy
            pair_g[i, k, 2] = gz
            sx += gx
            sy += gy
            sz += gz
            d += c
            if kind[j] != FLUID:
                m += c * _mirror_ratio(rx, ry, rz, to_surface[j, 0], to_surface[j, 1], to_surface[j, 2])
        diag[i] = d
        mirror[i] = m
        nested_sum[i, 0] = sx
        nested_sum[i, 1] = sy
        nested_sum[i, 2] = sz
        largest = max(largest, d)
    return largest


@jit
def _pair_coefficients(ps, grid, nb, phys, vs):
    """The operator's pair coefficients (:func:`_viscous_coefficients`), with implicit WCSPH's
    acoustic sums (:func:`_acoustic_coefficients`); returns ``max_i d_i``."""
    largest = _viscous_coefficients(ps, grid, nb, phys, vs)
    acoustic_coefficients(ps, grid, nb, phys, vs)
    return largest


@jit
def wall_normal(to_surface, w):
    """The unit normal of wall row ``w``'s surface (along its offset to the nearest surface point);
    zeros where no surface is in reach."""
    x = to_surface[w, 0]
    y = to_surface[w, 1]
    z = to_surface[w, 2]
    norm = math.sqrt(x * x + y * y + z * z)
    if norm == 0.0:
        return 0.0, 0.0, 0.0
    return x / norm, y / norm, z / norm


@pjit
def _acoustic_coefficients(ps, grid, nb, phys, vs):
    """Implicit WCSPH, per fluid row, once per solve: ``vs.acoustic_sum`` ``sum_j m_j grad_i W_ij``
    (fluid and wall neighbours), ``vs.acoustic_diag`` the acoustic term's diagonal (averaged
    over the components; the wall rows' ``D_w`` depend on the fluid row too), its mean over the
    fluid rows in ``vs.acoustic[1]`` (the preconditioner's, :func:`acoustic_preconditioner`) and
    ``vs.wall_pairs`` the row's wall neighbours (the rows :func:`acoustic_divergence` scatters
    the walls' ``D_w`` from)."""
    pos = ps.pos
    mass = ps.mass
    kind = ps.kind
    to_surface = ps.to_surface
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    acoustic_sum = vs.acoustic_sum
    acoustic_diag = vs.acoustic_diag
    wall_pairs = vs.wall_pairs
    periodic = grid.periodic
    length = grid.length
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    inv_dim = 1.0 / phys.dim
    total = 0.0
    rows = 0
    for i in prange(kind.shape[0]):
        ax = 0.0
        ay = 0.0
        az = 0.0
        aq = 0.0
        walls = 0
        if kind[i] == FLUID:
            for k in range(nbr_n[i]):
                j = nbr[i, k]
                rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                           px, py, pz, lx, ly, lz)
                wm = mass[j] * nbr_f[i, k]  # m_j grad_i W_ij = wm r_ij
                ax += wm * rx
                ay += wm * ry
                az += wm * rz
                # D_j's dependence on x_i (m_i grad_j W_ji; a wall's along its normal), weighted by
                # m_j, per m_i
                if kind[j] == FLUID:
                    aq += mass[i] / mass[j] * wm * wm * (rx * rx + ry * ry + rz * rz)
                else:
                    nx, ny, nz = wall_normal(to_surface, j)
                    rn = rx * nx + ry * ny + rz * nz
                    aq += vs.wall_implicit[j] * mass[i] / mass[j] * wm * wm * rn * rn
                    walls += 1
        acoustic_sum[i, 0] = ax
        acoustic_sum[i, 1] = ay
        acoustic_sum[i, 2] = az
        a = inv_dim * (ax * ax + ay * ay + az * az + aq)
        acoustic_diag[i] = a
        wall_pairs[i] = walls
        if kind[i] == FLUID:
            total += a
            rows += 1
    vs.acoustic[1] = total / max(rows, 1)


@pjit
def _transposed_gradient(ps, nb, phys, x, walls_on, tg):
    """``T_i = eta_i s_i (grad x)_i^T`` of fluid rows into ``tg`` (row-major 3x3; ``s_i`` the
    nested term's share, :func:`sphflow.engine.forces.nested_viscosity_share`), from the pair
    weights (:func:`_row_gradient`); wall velocities enter through ``x``'s wall rows. Wall
    rows get their pass-A value (``s_i stress_t``) with ``walls_on``, else 0. The gradient
    is corrected only where the pair terms are (``kernel_correction = "full"``), and there
    ``tg`` holds ``T_i B_i``: the divergence ``sum_j (T_i B_i + T_j B_j) . pair_g`` is then
    minus the adjoint of the corrected gradient, and the operator symmetric (with
    ``(B_i + B_j)/2`` in the divergence it was 1.6e-2 off, relative, on a slump). With
    ``"gradient"`` the divergence is plain, and so is the gradient beside it (a corrected
    one made the operator 2.9e-3 unsymmetric; the Picard update still takes the corrected
    ``|D|``)."""
    kind = ps.kind
    eta = ps.eta
    stress_t = ps.stress_t
    share = ps.nested_share
    kcorr = ps.kernel_correction
    nbr = nb.nbr
    nbr_n = nb.nbr_n
    pair_w = nb.pair_w
    corrected = phys.pair_corrected
    three_d = phys.dim == 3
    for i in prange(kind.shape[0]):
        if kind[i] != FLUID:
            for a in range(9):
                tg[i, a] = share[i] * stress_t[i, a] if walls_on else 0.0
            continue
        gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz = _row_gradient(i, nbr, nbr_n, pair_w, x, three_d,
                                                                    corrected, kcorr)
        e = eta[i] * share[i]
        t = (e * gxx, e * gyx, e * gzx, e * gxy, e * gyy, e * gzy, e * gxz, e * gyz, e * gzz)
        if corrected:  # T B_i: the same right product as the gradient's
            t = corrected_gradient(t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8], kcorr, i)
        for a in range(9):
            tg[i, a] = t[a]


@pjit
def _pair_product(ps, nb, phys, vs, x, tg, out, add_x, sm, sn, sa, nested, walls):
    """``out = [x] + sm a_morris(x) + sn a_nested(x) + sa (G q)`` on fluid rows (``x`` added with
    ``add_x``), with implicit WCSPH's symmetric-form gradient of ``q = vs.divergence`` (set before;
    minus the adjoint of :func:`acoustic_divergence` in the mass inner product; nothing for the
    other records, :func:`acoustic_pair`), in the same pass over the pairs::

        (G q)_i = sum_j m_j (q_i + q_j) grad_i W_ij       (fluid and wall j)

    From the pair coefficients of :func:`_pair_coefficients` and ``tg`` (``T``
    of ``x``, :func:`_transposed_gradient`). The Morris term is
    ``sum_j c_ij x_j - d_i x_i`` plus the walls (``walls``): WALLS_ZERO holds them at zero
    with the per-pair mirror ``x_w = -beta x_i`` (``- mirror_i x_i``: the homogeneous
    operator of the solve); WALLS_GIVEN takes their velocity from ``x``'s wall rows (the
    ghost velocities); WALLS_MIRROR the whole mirror ``x_w = g_w - beta (x_i - v_i(t))``
    (``g_w`` in ``x``'s wall rows: ``mirror_i (v_i(t) - x_i)`` more). The nested term is
    ``T_i . sum_j g_ij + sum_j T_j . g_ij``. In 2D the z parts (zero) are left out.
    Returns ``sum_i m_i x_i . out_i``."""
    kind = ps.kind
    mass = ps.mass
    vel_old = ps.vel_old
    nbr = nb.nbr
    nbr_n = nb.nbr_n
    pair_c = nb.pair_c
    pair_g = nb.pair_g
    diag = vs.morris_diag
    mirror = vs.mirror
    nested_sum = vs.nested_sum
    rho = ps.rho
    to_surface = ps.to_surface
    pair_w = nb.pair_w
    xo = 1.0 if add_x else 0.0
    three_d = phys.dim == 3  # in 2D the z parts are zero: half the multiply-adds
    morris = sm != 0.0  # an explicit Morris term (theta = 0, EXPLICIT_STIFFNESS) is out of the product
    dot = 0.0
    for i in prange(kind.shape[0]):
        if kind[i] != FLUID:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0
            continue
        ax = 0.0
        ay = 0.0
        az = 0.0
        bx = 0.0
        by = 0.0
        bz = 0.0
        px, py, pz = acoustic_row(vs, i)
        if three_d:
            for k in range(nbr_n[i]):
                j = nbr[i, k]
                if morris:
                    c = pair_c[i, k]
                    ax += c * x[j, 0]
                    ay += c * x[j, 1]
                    az += c * x[j, 2]
                q, qn = acoustic_pair(vs, rho, j)
                px += q * pair_w[i, k, 0]
                py += q * pair_w[i, k, 1]
                pz += q * pair_w[i, k, 2]
                if qn != 0.0:  # a wall's own change, along its normal
                    nx, ny, nz = wall_normal(to_surface, j)
                    qn *= nx * pair_w[i, k, 0] + ny * pair_w[i, k, 1] + nz * pair_w[i, k, 2]
                    px += qn * nx
                    py += qn * ny
                    pz += qn * nz
                if nested:
                    gx = pair_g[i, k, 0]
                    gy = pair_g[i, k, 1]
                    gz = pair_g[i, k, 2]
                    bx += tg[j, 0] * gx + tg[j, 1] * gy + tg[j, 2] * gz
                    by += tg[j, 3] * gx + tg[j, 4] * gy + tg[j, 5] * gz
                    bz += tg[j, 6] * gx + tg[j, 7] * gy + tg[j, 8] * gz
        else:
            for k in range(nbr_n[i]):
                j = nbr[i, k]
                if morris:
                    c = pair_c[i, k]
                    ax += c * x[j, 0]
                    ay += c * x[j, 1]
                q, qn = acoustic_pair(vs, rho, j)
                px += q * pair_w[i, k, 0]
                py += q * pair_w[i, k, 1]
                if qn != 0.0:
                    nx, ny, _ = wall_normal(to_surface, j)
                    qn *= nx * pair_w[i, k, 0] + ny * pair_w[i, k, 1]
                    px += qn * nx
                    py += qn * ny
                if nested:
                    gx = pair_g[i, k, 0]
                    gy = pair_g[i, k, 1]
                    bx += tg[j, 0] * gx + tg[j, 1] * gy
                    by += tg[j, 3] * gx + tg[j, 4] * gy
        d = diag[i]
        if walls != WALLS_GIVEN:
            d += mirror[i]
        ax -= d * x[i, 0]
        ay -= d * x[i, 1]
        az -= d * x[i, 2]
        if walls == WALLS_MIRROR:
            ax += mirror[i] * vel_old[i, 0]
            ay += mirror[i] * vel_old[i, 1]
            az += mirror[i] * vel_old[i, 2]
        if nested:
            sx = nested_sum[i, 0]
            sy = nested_sum[i, 1]
            sz = nested_sum[i, 2]
            bx += tg[i, 0] * sx + tg[i, 1] * sy + tg[i, 2] * sz
            by += tg[i, 3] * sx + tg[i, 4] * sy + tg[i, 5] * sz
            bz += tg[i, 6] * sx + tg[i, 7] * sy + tg[i, 8] * sz
        ox = xo * x[i, 0] + sm * ax + sn * bx + sa * px
        oy = xo * x[i, 1] + sm * ay + sn * by + sa * py
        oz = xo * x[i, 2] + sm * az + sn * bz + sa * pz
        out[i, 0] = ox
        out[i, 1] = oy
        out[i, 2] = oz
        dot += mass[i] * (x[i, 0] * ox + x[i, 1] * oy + x[i, 2] * oz)
    return dot


@pjit
def acoustic_divergence(ps, nb, vs, x, walls, div):
    """Implicit WCSPH: the continuity density rate of the velocity ``x`` on fluid and wall rows,
    WCSPH's own (a wall neighbour at its own velocity ``u_w``, taken only with ``walls``: the
    affine part; 0 in the homogeneous one, where ``x`` is 0 on wall rows)::

        D_i(x) = sum_j m_j (x_i - x_j) . grad_i W_ij       (fluid row i: fluid and wall j)
        D_w(x) = sum_i m_i ((x_i - x_w) . n_w) (n_w . grad_i W_iw)
                                                           (wall row w: its fluid neighbours i,
                                                            along its normal, :func:`wall_normal`)

    ``D_i`` into ``div`` (0 on wall rows), ``D_w`` into ``vs.wall_rate``, only on the walls whose
    change is solved (``vs.wall_implicit``, :func:`_implicit_walls`; 0 on the others), scattered
    from the fluid rows' lists (:func:`_wall_divergence`)."""
    kind = ps.kind
    rho = ps.rho
    vel = ps.vel
    nbr = nb.nbr
    nbr_n = nb.nbr_n
    pair_w = nb.pair_w
    asum = vs.acoustic_sum
    n = kind.shape[0]
    wall_rate = vs.wall_rate
    for i in prange(n):
        wall_rate[i] = 0.0
        if kind[i] != FLUID:
            div[i] = 0.0
            continue
        d = x[i, 0] * asum[i, 0] + x[i, 1] * asum[i, 1] + x[i, 2] * asum[i, 2]
        if walls:
            for k in range(nbr_n[i]):
                j = nbr[i, k]
                u = x[j] if kind[j] == FLUID else vel[j]
                d -= rho[j] * (u[0] * pair_w[i, k, 0] + u[1] * pair_w[i, k, 1] + u[2] * pair_w[i, k, 2])
        else:
            # m_j grad_i W_ij = rho_j V_j F_ij r_ij; the wall rows of x are 0
            for k in range(nbr_n[i]):
                j = nbr[i, k]
                d -= rho[j] * (x[j, 0] * pair_w[i, k, 0] + x[j, 1] * pair_w[i, k, 1] + x[j, 2] * pair_w[i, k, 2])
        div[i] = d
    _wall_divergence(ps, nb, vs, x, walls, bool(False), bool(True), wall_rate)


@jit
def _wall_divergence(ps, nb, vs, x, walls, every_row, masked, rate):
    """The wall rows' ``D_w(x)`` of :func:`acoustic_divergence`, added into ``rate`` (0 there):
    scattered from the fluid rows' lists (walls keep none), from every fluid row or (not
    ``every_row``) those :func:`_acoustic_coefficients` found with wall neighbours, and (``masked``)
    only into the walls whose change is solved (``vs.wall_implicit``)."""
    kind = ps.kind
    mass = ps.mass
    rho = ps.rho
    vel = ps.vel
    to_surface = ps.to_surface
    nbr = nb.nbr
    nbr_n = nb.nbr_n
    pair_w = nb.pair_w
    for i in range(kind.shape[0]):
        if kind[i] != FLUID or not (every_row or vs.wall_pairs[i] > 0):
            continue
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            if kind[j] == FLUID or (masked and vs.wall_implicit[j] == 0.0):
                continue
            s = mass[i] * rho[j] / mass[j]  # m_i grad_i W_ij = (m_i / V_j) V_j F_ij r_ij
            ux = x[i, 0]
            uy = x[i, 1]
            uz = x[i, 2]
            if walls:
                ux -= vel[j, 0]
                uy -= vel[j, 1]
                uz -= vel[j, 2]
            nx, ny, nz = wall_normal(to_surface, j)
            rate[j] += s * (ux * nx + uy * ny + uz * nz) * (nx * pair_w[i, k, 0] + ny * pair_w[i, k, 1]
                                                            + nz * pair_w[i, k, 2])


@jit
def _implicit_walls(ps, nb, vs, c2dt):
    """Implicit WCSPH: the walls whose pressure change is solved (``vs.wall_implicit`` 1) and those
    that keep Adami's ``p_w(t)`` (0): where the fluid's predicted velocity ``v*`` would take the wall
    into tension, ``p_w(t) + c0^2 dt D_w(v*) <= 0`` (``c2dt = c0^2 dt``; fluid leaving a wall is not
    held back). ``vs.wall_rate`` is the scratch (the solve sets it again)."""
    kind = ps.kind
    rate = vs.wall_rate
    for w in range(kind.shape[0]):
        rate[w] = 0.0
    _wall_divergence(ps, nb, vs, ps.vel, bool(True), bool(True), bool(False), rate)
    for w in range(kind.shape[0]):
        if kind[w] != FLUID:
            vs.wall_implicit[w] = 1.0 if ps.p[w] + c2dt * rate[w] > 0.0 else 0.0


@pjit
def _add_pressure(p, scale, div):
    """Implicit WCSPH's affine part: ``div_k += scale p_k`` on every row, ``p(t)`` in the units
    of ``D`` (``scale = 1 / (c0^2 dt)``; a wall's is Adami's, :func:`sphflow.engine.boundary.wall_pressure_adami2012`)."""
    for k in prange(p.shape[0]):
        div[k] += scale * p[k]


@jit_inline
def _apply(ps, nb, phys, vs, x, out, dt):
    """``out = B x = x - dt (theta a_morris + a_nested + a_acoustic)(x)`` on fluid rows
    (homogeneous: ``x`` is zero on wall rows), from the pair coefficients
    (:func:`_pair_coefficients` first); returns ``sum_i m_i x_i . (B x)_i``. The acoustic
    term (implicit WCSPH, ``vs.acoustic[0] = c0^2 dt / rho0^2 > 0``) is
    ``a_acoustic = -(c0^2 dt / rho0^2) G D``: the pressure ``c0^2 dt D_i(x)`` the step's
    density change adds, so ``<x, B x>_M`` gains ``dt (c0^2 dt / rho0^2) sum_i m_i D_i^2``."""
    nested = phys.scheme == MORRIS_FULL
    if nested:
        _transposed_gradient(ps, nb, phys, x, bool(False), vs.tg)
    sa = acoustic_pressure(ps, nb, phys, vs, x, bool(False))  # the pressure's weight c0^2 dt / rho0^2 (0: none)
    return _pair_product(ps, nb, phys, vs, x, vs.tg, out, bool(True), -vs.theta_step[0] * dt, -dt, dt * sa, nested,
                         int(WALLS_ZERO))


@jit_inline
def _affine_acceleration(ps, nb, phys, vs, x, out, theta):
    """``out = theta a_morris(x) + a_nested(x) (+ a_acoustic(x))`` on fluid rows with the walls
    as the step has them: ``x``'s wall rows hold the ghost velocities, the Morris pairs take the
    per-pair mirror and the nested term the walls' pass-A ``T``, the acoustic term the walls'
    own velocities (the affine operator, ``a_lin(x) + a(0)``: the first guess's residual, and
    at ``x = 0`` on fluid rows the walls' part)."""
    nested = phys.scheme == MORRIS_FULL
    if nested:
        _transposed_gradient(ps, nb, phys, x, bool(True), vs.tg)
    sa = acoustic_pressure(ps, nb, phys, vs, x, bool(True))
    _pair_product(ps, nb, phys, vs, x, vs.tg, out, bool(False), theta, 1.0, -sa, nested, int(WALLS_MIRROR))


@pjit
def _invert_diagonal(kind, dt, diag, mirror, inverse):
    """The Jacobi preconditioner ``1 / (1 + dt (d_i + mirror_i))`` of ``B`` (its Morris
    diagonal; the nested term's 3x3 block with it took 2 % fewer iterations on a J = 1e4
    slump and cost more than it saved) on fluid rows."""
    for i in prange(diag.shape[0]):
        inverse[i] = 1.0 / (1.0 + dt * (diag[i] + mirror[i])) if kind[i] == FLUID else 0.0


@pjit
def _add_acoustic_diagonal(kind, shift, inverse):
    """Implicit WCSPH: ``shift`` (the acoustic term's mean diagonal) into the Jacobi preconditioner."""
    for i in prange(inverse.shape[0]):
        if kind[i] == FLUID:
            inverse[i] = 1.0 / (1.0 / inverse[i] + shift)


@pjit
def _step(kind, mass, diag, x, p, r, q, z, alpha):
    """``x += alpha p``, ``r -= alpha q``, ``z = D^-1 r`` on fluid rows; returns
    ``(r . r)_M`` and ``(r . z)_M``."""
    rr = 0.0
    rz = 0.0
    for i in prange(x.shape[0]):
        if kind[i] != FLUID:
            continue
        d = diag[i]
        m = mass[i]
        for a in range(3):
            x[i, a] += alpha * p[i, a]
            ra = r[i, a] - alpha * q[i, a]
            r[i, a] = ra
            za = d * ra
            z[i, a] = za
            rr += m * ra * ra
            rz += m * ra * za
    return rr, rz


@pjit
def _direction(kind, z, beta, p):
    """``p = z + beta p`` on fluid rows (walls stay 0)."""
    for i in prange(z.shape[0]):
        if kind[i] == FLUID:
            for a in range(3):
                p[i, a] = z[i, a] + beta * p[i, a]
        else:
            for a in range(3):
                p[i, a] = 0.0


class ViscousOperator(NamedTuple):
    """The implicit viscous step's system ``B x = b`` for :func:`sphflow.engine.cg.conjugate_gradients`:
    Jacobi-preconditioned in the mass inner product with the stiff rows' coarse level
    (:mod:`sphflow.engine.coarse`: ``labels``, ``coarse`` = ``E^-1``, empty without one), stopped at
    a mass-weighted rms residual of ``target``."""

    ps: object
    nb: object
    phys: object
    vs: object
    dt: float
    target: float
    labels: object
    coarse: object


def _is_viscous_operator(op) -> bool:
    return isinstance(op, types.BaseNamedTuple) and op.instance_class is ViscousOperator


@overload(cg_start)
def _viscous_start(op):
    if not _is_viscous_operator(op):
        return None

    def start(op):
        vs = op.vs
        kind = op.ps.kind
        rr, rz = _step(kind, op.ps.mass, vs.diag, vs.x, vs.p, vs.r, vs.q, vs.z, 0.0)
        rz += coarse_correct(op.ps.mass, op.labels, op.coarse, vs.r, vs.z)
        residual = math.sqrt(rr / vs.fluid_mass)
        done = not residual > op.target
        if not done:
            _direction(kind, vs.z, 0.0, vs.p)
        return rz, done, residual
    return start


@overload(cg_apply)
def _viscous_apply(op):
    if not _is_viscous_operator(op):
        return None

    def apply(op):
        return _apply(op.ps, op.nb, op.phys, op.vs, op.vs.p, op.vs.q, op.dt)
    return apply


@overload(cg_update)
def _viscous_update(op, alpha):
    if not _is_viscous_operator(op):
        return None

    def update(op, alpha):
        vs = op.vs
        rr, rz = _step(op.ps.kind, op.ps.mass, vs.diag, vs.x, vs.p, vs.r, vs.q, vs.z, alpha)
        rz += coarse_correct(op.ps.mass, op.labels, op.coarse, vs.r, vs.z)
        residual = math.sqrt(rr / vs.fluid_mass)
        return rz, residual <= op.target, residual
    return update


@overload(cg_direction)
def _viscous_direction(op, beta):
    if not _is_viscous_operator(op):
        return None

    def direction(op, beta):
        _direction(op.ps.kind, op.vs.z, beta, op.vs.p)
    return direction


@jit_inline
def _cg(ps, grid, nb, phys, vs, dt):
    """CG in the mass inner product on ``B x = b``, from ``vs.x`` with its residual in ``vs.r``,
    Jacobi-preconditioned with the stiff rows' coarse level (:func:`sphflow.engine.coarse.coarse_space`,
    with implicit WCSPH's acoustic shift); returns
    (iterations, mass-weighted rms residual / dt)."""
    kind = ps.kind
    target = vs.tolerance * vs.force_scale * dt
    h = vs.theta_step[0] * dt
    _invert_diagonal(kind, h, vs.morris_diag, vs.mirror, vs.diag)
    acoustic_preconditioner(kind, dt, vs, vs.diag)
    labels = np.empty(kind.shape[0], np.int64)
    coarse = coarse_space(kind, ps.mass, nb.cell_of, grid.ncell, nb.nbr, nb.nbr_n, nb.pair_c, vs.morris_diag, vs.mirror,
                          h, acoustic_shift(dt, vs), labels)
    it, residual = conjugate_gradients(ViscousOperator(ps, nb, phys, vs, dt, target, labels, coarse),
                                       vs.max_iterations)
    return it, residual / dt


@jit_inline
def _residual(ps, nb, phys, vs, dt):
    """``r = b - B x`` on fluid rows (walls 0), for a restart from ``vs.x``."""
    kind = ps.kind
    x = vs.x
    for i in range(x.shape[0]):
        if kind[i] != FLUID:
            for a in range(3):
                x[i, a] = 0.0
    _apply(ps, nb, phys, vs, x, vs.q, dt)
    for i in range(x.shape[0]):
        for a in range(3):
            vs.r[i, a] = vs.b[i, a] - vs.q[i, a] if kind[i] == FLUID else 0.0


@pjit
def _update_viscosity(ps, grid, nb, phys, x):
    """``|D|`` and ``eta`` of fluid rows from the velocity ``x`` (wall rows: their ghost
    velocities), with the step's pair weights (and pass A's quadratic fit with
    ``kernel_correction = "quadratic"``); returns the largest relative change of ``eta``."""
    kind = ps.kind
    eta = ps.eta
    shear_rate = ps.shear_rate
    temp = ps.temp
    kcorr = ps.kernel_correction
    nbr = nb.nbr
    nbr_n = nb.nbr_n
    pair_w = nb.pair_w
    corrected = phys.corrected
    quadratic = phys.quadratic
    pos = ps.pos
    mass = ps.mass
    rho = ps.rho
    nbr_f = nb.nbr_f
    h2 = phys.h * phys.h
    three_d = phys.dim == 3
    law = phys.law_id
    law_params = phys.law_params
    thermal = phys.thermal
    change = 0.0
    for i in prange(kind.shape[0]):
        if kind[i] != FLUID:
            continue
        gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz = _row_gradient(i, nbr, nbr_n, pair_w, x, three_d,
                                                                    corrected, kcorr)
        if quadratic:
            gxx, gxy, gyx, gyy = quadratic_row_gradient(i, gxx, gxy, gyx, gyy, pos, x, mass, rho, nbr, nbr_f, nbr_n,
                                                        grid.periodic, grid.length, kcorr, h2)
        g = deformation_intensity(gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz)
        e = viscosity_at(law, law_params, thermal, temp[i], g)
        change = max(change, abs(e - eta[i]) / max(e, eta[i]))
        eta[i] = e
        shear_rate[i] = g
    return change


@jit_inline
def _walls_rhs(ps, nb, phys, vs, dt):
    """``b = v*' + dt (theta a_morris + a_nested)(0)``: the walls' part, fluid at zero,
    walls at their ghost velocities and pass-A ``T`` (for a restart of the solve)."""
    kind = ps.kind
    c = vs.c
    b = vs.b
    for i in range(c.shape[0]):
        for a in range(3):
            c[i, a] = 0.0 if kind[i] == FLUID else ps.vvisc[i, a]
    _affine_acceleration(ps, nb, phys, vs, c, b, vs.theta_step[0])
    for i in range(c.shape[0]):
        for a in range(3):
            b[i, a] = vs.vstar[i, a] + dt * b[i, a] if kind[i] == FLUID else 0.0


@jit_inline
def _extrapolate(ps, vs, dt, step):
    """The first guess in ``vs.x``: ``v(t)`` on fluid rows, moved on by extrapolating the
    velocities at the start of the last solves to ``t + dt``: quadratically through
    ``v(t)``, ``v(t - h1)``, ``v(t - h1 - h2)`` (Lagrange) when the two steps before (numbers
    ``step - 1`` and ``step - 2``, lengths ``h1`` and ``h2``) also solved, linearly through
    the first two when only the last did. On a J = 1e4 slump at H/dx 20 the quadratic guess
    took 3.3 CG iterations a step against 6.8 for the linear one and 13 for ``v(t)``; a
    cubic one took 3.9 (it amplifies the steps' noise more). Wall rows get the ghost
    velocities (for the guess's residual, :func:`implicit_viscous_step`). Then the
    history moves on by this step's number, ``dt`` and ``v(t)``."""
    vel_old = ps.vel_old
    vel_prev = ps.vel_prev
    vel_prev2 = ps.vel_prev2
    vvisc = ps.vvisc
    kind = ps.kind
    x = vs.x
    previous = vs.previous  # the last solve's step number and dt, the one before's
    h1 = previous[1]
    h2 = previous[3]
    c0 = 1.0
    c1 = 0.0
    c2 = 0.0
    if previous[0] == step - 1.0 and h1 > 0.0:
        if previous[2] == step - 2.0 and h2 > 0.0:
            c0 = (dt + h1) * (dt + h1 + h2) / (h1 * (h1 + h2))
            c1 = -dt * (dt + h1 + h2) / (h1 * h2)
            c2 = dt * (dt + h1) / ((h1 + h2) * h2)
        else:
            c0 = 1.0 + dt / h1
            c1 = -dt / h1
    for i in range(kind.shape[0]):
        for a in range(3):
            if kind[i] == FLUID:
                x[i, a] = c0 * vel_old[i, a] + c1 * vel_prev[i, a] + c2 * vel_prev2[i, a]
            else:
                x[i, a] = vvisc[i, a]
            vel_prev2[i, a] = vel_prev[i, a]
            vel_prev[i, a] = vel_old[i, a]
    previous[2] = previous[0]
    previous[3] = previous[1]
    previous[0] = step
    previous[1] = dt


@jit
def _solve(ps, grid, nb, phys, vs, h, theta, log):
    """``x = vel + h ((1 - theta) a_morris(vel_old) + theta a_morris(x) + a_nested(x))`` from
    the first guess in ``vs.x`` (fluid rows; wall rows hold the ghost velocities), with the
    operator (``eta``, ghost velocities, wall ``T``) of pass A at ``vel_old``; ``vel = x`` at
    the end. The guess's residual takes one application of the affine operator
    (``a(v) = a_lin(v) + a(0)``): ``r0 = vel - x0 + h a(x0)``. Adds the iterations to
    ``log.viscous_iterations``, keeps the largest residual in ``log.viscous_residual``;
    returns True when a solve failed (its residual left above ``FAILED_RESIDUAL`` times the
    tolerance)."""
    vel = ps.vel
    vvisc = ps.vvisc
    vel_old = ps.vel_old
    kind = ps.kind
    x = vs.x
    r = vs.r
    tg = vs.tg
    a_old = vs.a_old
    vstar = vs.vstar
    n = vel.shape[0]
    vs.theta_step[0] = theta
    _affine_acceleration(ps, nb, phys, vs, x, r, theta)
    # the explicit share of the Morris term, at v(t) (vvisc: v(t) on fluid rows, ghost
    # velocities on walls; the nested term's weight is 0 here), kept for the restarts' v*'
    if theta < 1.0:
        _pair_product(ps, nb, phys, vs, vvisc, tg, a_old, bool(False), 1.0 - theta, 0.0, 0.0, bool(False),
                      int(WALLS_GIVEN))
    else:
        a_old[:] = 0.0
    for i in range(n):
        for a in range(3):
            if kind[i] == FLUID:
                r[i, a] = vel[i, a] - x[i, a] + h * (r[i, a] + a_old[i, a])
                vstar[i, a] = vel[i, a] + h * a_old[i, a]  # v*' for the restarts
            else:
                x[i, a] = 0.0
                r[i, a] = 0.0
                vstar[i, a] = 0.0
    passes = 0
    restart = False
    failed = False
    while True:
        picard = 0
        while True:
            if restart:
                _walls_rhs(ps, nb, phys, vs, h)
                _residual(ps, nb, phys, vs, h)
            iterations, residual = _cg(ps, grid, nb, phys, vs, h)
            restart = True
            log.viscous_iterations[0] += iterations
            log.viscous_residual[0] = max(log.viscous_residual[0], residual / vs.force_scale)
            failed = failed or residual > FAILED_RESIDUAL * vs.tolerance * vs.force_scale
            picard += 1
            if picard >= picard_solves(vs):
                break
            for i in range(n):
                if kind[i] != FLUID:
                    for a in range(3):
                        x[i, a] = vvisc[i, a]
            change = _update_viscosity(ps, grid, nb, phys, x)
            nested_viscosity_share(ps, nb, phys)
            _pair_coefficients(ps, grid, nb, phys, vs)  # the operator follows eta
            if change < vs.picard_tolerance:
                break
        passes += 1
        for i in range(n):
            if kind[i] == FLUID:
                for a in range(3):
                    vel[i, a] = x[i, a]
        if passes >= vs.wall_passes:
            break
        # outer correction: refit the ghost velocities to the new fluid velocities (and
        # measure the mirror's change of v_i from there)
        for i in range(n):
            if kind[i] == FLUID:
                for a in range(3):
                    vel_old[i, a] = vel[i, a]
        wall_ghost_velocity(ps, grid, nb, phys, vel)
    return failed


# TR-BDF2 (Bank et al. 1985; Hosea & Shampine 1996) with gamma = 2 - sqrt(2): both stages
# solve with the same operator, (I - (gamma / 2) dt A), so the pair coefficients serve both
TR_BDF2_GAMMA = 2.0 - math.sqrt(2.0)
# the second stage: v(t + dt) = w_g v_g - (w_g - 1) v(t) + (gamma / 2) dt a(v(t + dt))
TR_BDF2_W = 1.0 / (TR_BDF2_GAMMA * (2.0 - TR_BDF2_GAMMA))


# the time-error controller (:func:`_control_time_error`): the next step from this one's estimate
ERROR_SAFETY = 0.9
ERROR_SHRINK = 0.2  # the next step at least this share of the step taken
ERROR_GROWTH = 2.0  # and at most this factor over the last step the estimate allowed


@jit
def controlled_step(dt, error, last):
    """The next step after one of ``dt`` that left ``error`` times the tolerance (backward Euler: the
    error goes as dt^2): ``dt * ERROR_SAFETY / sqrt(error)``, at least ``ERROR_SHRINK dt``, at most
    ``ERROR_GROWTH`` times the ``last`` step allowed; unbounded (but for that) at no error."""
    step = math.inf
    if error > 0.0:
        step = dt * max(ERROR_SHRINK, ERROR_SAFETY / math.sqrt(error))
    return min(step, ERROR_GROWTH * last)


@pjit
def _viscous_acceleration_change(kind, mass, vel, v_in, visc_acc, inv_dt, valid):
    """``a_i = (v_i(t + dt) - v*_i) / dt`` into ``visc_acc`` on fluid rows; returns
    ``sum_i m_i |a_i - a_i(last step)|^2`` (0 unless ``valid``: the last step solved too)."""
    s = 0.0
    for i in prange(kind.shape[0]):
        if kind[i] != FLUID:
            continue
        d = 0.0
        for a in range(3):
            an = (vel[i, a] - v_in[i, a]) * inv_dt
            da = an - visc_acc[i, a]
            d += da * da
            visc_acc[i, a] = an
        if valid:
            s += mass[i] * d
    return s


@jit_inline
def _control_time_error(ps, vs, dt):
    """Backward Euler's local time error and the next step it allows (``vs.error_dt``).

    The step's viscous acceleration is ``a(t + dt) = (v(t + dt) - v*) / dt``; its local error
    is ``dt^2 / 2 da/dt``, estimated from the last step's ``a(t)`` as ``e_i = dt / 2 |a_i(t + dt)
    - a_i(t)|`` (the difference of two consecutive implicit accelerations, not of ``a`` at
    ``v(t)``: a stiff mode the step damps leaves no trace in it). Its mass-weighted rms over
    the fluid, over ``time_tolerance * velocity_scale``, is ``err``; the next step is
    ``dt * ERROR_SAFETY / sqrt(err)`` (``e ~ dt^2``), between ``ERROR_SHRINK dt`` and
    ``ERROR_GROWTH`` times the last one. A step is never redone: the estimate sets the next, and
    the first step, which has no estimate, is the one ``vs.error_dt`` starts with (the runner's:
    the explicit viscous limit), from which the steps grow."""
    previous = vs.previous
    valid = previous[2] == previous[0] - 1.0
    s = _viscous_acceleration_change(ps.kind, ps.mass, ps.vel, vs.v_in, ps.visc_acc, 1.0 / dt, valid)
    if not valid:
        return
    error = 0.5 * dt * math.sqrt(s / vs.fluid_mass) / (vs.time_tolerance * vs.velocity_scale)
    vs.error_dt[0] = controlled_step(dt, error, vs.error_dt[0])


def time_error_limit(vs, dt, limit):
    """``(dt, limit)`` shortened to the step the implicit theta scheme's time-error estimate allows
    (:func:`_control_time_error`, limit ``time_error``); unchanged for an explicit run."""
    raise NotImplementedError("called from compiled code only")


@overload(time_error_limit)
def _time_error_limit_for(vs, dt, limit):
    if isinstance(vs, types.BaseNamedTuple) and vs.instance_class is NoViscousSolver:
        def unchanged(vs, dt, limit):
            return dt, limit
        return unchanged

    def limited(vs, dt, limit):
        if vs.error_dt[0] < dt:
            return vs.error_dt[0], LIMIT_TIME_ERROR
        return dt, limit
    return limited


@jit_inline
def implicit_viscous_step(ps, grid, nb, phys, vs, dt, log):
    """The implicit step for the viscous force, after the non-viscous kicks.

    Expects ``ps.vel = v*`` (``v(t) + dt/2 (a_nv(t) + a_nv(t + dt))``: the leapfrog of
    the other forces) and ``ps.vel_old = v(t)``, with the operator (``eta``, ghost
    velocities, wall ``T``) of pass A taken at ``v(t)`` (``ps.vvisc``), the non-viscous
    kicks held as a constant acceleration ``F = (v* - v(t)) / dt`` over the step.

    Theta scheme (``vs.tr_bdf2`` False): one solve of
    ``v = v* + dt ((1 - theta) a_morris(v(t)) + theta a_morris(v) + a_nested(v))``.

    TR-BDF2 (second order and L-stable: the stiff modes are damped, the slow ones keep
    second order): the trapezoidal rule to ``t + gamma dt``, written as backward Euler to
    its midpoint, ``x1 = v(t) + h (F + a(x1))`` with ``h = gamma dt / 2`` and
    ``v_g = 2 x1 - v(t)``; then BDF2 through ``v(t), v_g``:
    ``v = w v_g - (w - 1) v(t) + h (F + a(v))``. Two solves of ``x - h a(x) = rhs``, each
    stopped when its residual over ``h`` (an acceleration) meets the tolerance.

    The first guess is :func:`_extrapolate`'s ``v(t + dt)`` (interpolated to ``t + h``
    for the first stage). Returns True when a solve failed.
    """
    vel = ps.vel
    kind = ps.kind
    x = vs.x
    guess = vs.guess
    n = vel.shape[0]
    v_in = vs.v_in
    for i in range(n):
        for a in range(3):
            v_in[i, a] = vel[i, a]
    largest_diagonal = _pair_coefficients(ps, grid, nb, phys, vs)
    _extrapolate(ps, vs, dt, float(log.limit_counts.sum()))
    if not vs.tr_bdf2:
        # theta for this step: the smallest (from vs.theta) that damps the stiffest mode by
        # at least RINGING a step, (1 - (1 - theta) x) / (1 + theta x) >= -RINGING with
        # x = dt lam, lam the lattice's largest eigenvalue over the diagonal
        # (vs.stiffness_ratio) times the largest diagonal
        stiffness = vs.stiffness_ratio * dt * largest_diagonal
        theta = vs.theta
        if stiffness < EXPLICIT_STIFFNESS:
            theta = 0.0
        else:
            theta = max(theta, (stiffness - 1.0 - RINGING) / (stiffness * (1.0 + RINGING)))
        failed = _solve(ps, grid, nb, phys, vs, dt, theta, log)
        log.viscous_solves[0] += 1
        _control_time_error(ps, vs, dt)
        return failed
    h = 0.5 * TR_BDF2_GAMMA * dt
    s = h / dt
    # v(t) is vel_prev from here (_extrapolate moved it on; wall passes move vel_old)
    vn = ps.vel_prev
    for i in range(n):
        for a in range(3):
            guess[i, a] = x[i, a]
            if kind[i] == FLUID:
                vel[i, a] = vn[i, a] + s * (vel[i, a] - vn[i, a])  # v(t) + h F
                x[i, a] = vn[i, a] + s * (x[i, a] - vn[i, a])
    failed = _solve(ps, grid, nb, phys, vs, h, 1.0, log)
    # second stage: rhs = w v_g - (w - 1) v(t) + h F = (v(t) + h F) + 2 w (x1 - v(t)),
    # v(t) + h F kept in vs.vstar by the first stage; its guess is _extrapolate's v(t + dt)
    # (through v_g instead: 11.3 CG iterations a step on a J = 1e4 slump against 8.6)
    vstar = vs.vstar
    for i in range(n):
        for a in range(3):
            if kind[i] == FLUID:
                vel[i, a] = vstar[i, a] + 2.0 * TR_BDF2_W * (vel[i, a] - vn[i, a])
                x[i, a] = guess[i, a]
            else:
                x[i, a] = ps.vvisc[i, a]
    failed = _solve(ps, grid, nb, phys, vs, h, 1.0, log) or failed
    log.viscous_solves[0] += 1
    return failed


def viscous_step(ps, grid, nb, phys, vs, dt, log):
    """The implicit viscous step of a run with a ViscousSolver, nothing for an explicit
    run (a NoViscousSolver): chosen by the record's type when the caller compiles, so an
    explicit run never compiles the solver (it doubled the cold compile time). Returns
    True when the solve failed (:func:`implicit_viscous_step`)."""
    raise NotImplementedError("called from compiled code only")


@overload(viscous_step)
def _viscous_step_for(ps, grid, nb, phys, vs, dt, log):
    if isinstance(vs, types.BaseNamedTuple) and vs.instance_class is NoViscousSolver:
        def nothing(ps, grid, nb, phys, vs, dt, log):
            return False
        return nothing

    def solve(ps, grid, nb, phys, vs, dt, log):
        return implicit_viscous_step(ps, grid, nb, phys, vs, dt, log)
    return solve


def _is_acoustic(vs):
    """Whether a viscous-solver record's type is implicit WCSPH's (the acoustic term compiled in)."""
    return isinstance(vs, types.BaseNamedTuple) and vs.instance_class is AcousticViscousSolver


def acoustic_coefficients(ps, grid, nb, phys, vs):
    """:func:`_acoustic_coefficients` for implicit WCSPH's record, nothing for the others (chosen
    by the record's type when the caller compiles, as the three below)."""
    raise NotImplementedError("called from compiled code only")


@overload(acoustic_coefficients)
def _acoustic_coefficients_for(ps, grid, nb, phys, vs):
    if not _is_acoustic(vs):
        def nothing(ps, grid, nb, phys, vs):
            return None
        return nothing

    def compute(ps, grid, nb, phys, vs):
        _acoustic_coefficients(ps, grid, nb, phys, vs)
    return compute


def acoustic_pressure(ps, nb, phys, vs, x, affine):
    """Implicit WCSPH: ``vs.divergence = D(x)`` (:func:`acoustic_divergence`) for
    :func:`_pair_product`'s pressure gradient; with ``affine`` the whole pressure
    ``p(t) + c0^2 dt D(x)`` in the units of ``D`` (the walls' own velocities, fluid ``p(t)`` from
    the density, walls' Adami's). Returns the weight ``c0^2 dt / rho0^2``; 0 and nothing else for
    the other records."""
    raise NotImplementedError("called from compiled code only")


@overload(acoustic_pressure)
def _acoustic_pressure_for(ps, nb, phys, vs, x, affine):
    if not _is_acoustic(vs):
        def nothing(ps, nb, phys, vs, x, affine):
            return 0.0
        return nothing

    def compute(ps, nb, phys, vs, x, affine):
        weight = vs.acoustic[0]
        acoustic_divergence(ps, nb, vs, x, affine, vs.divergence)
        if affine:
            # p(t) in the units of D: p / (c0^2 dt) = p / (weight rho0^2)
            _add_pressure(ps.p, 1.0 / (weight * phys.rho0 * phys.rho0), vs.divergence)
        return weight
    return compute


def acoustic_row(vs, i):
    """Implicit WCSPH: row ``i``'s own share of ``(G q)_i``, ``q_i sum_j m_j grad_i W_ij``
    (``vs.acoustic_sum``); zeros for the other records."""
    raise NotImplementedError("called from compiled code only")


@overload(acoustic_row)
def _acoustic_row_for(vs, i):
    if not _is_acoustic(vs):
        def nothing(vs, i):
            return 0.0, 0.0, 0.0
        return nothing

    def row(vs, i):
        q = vs.divergence[i]
        return q * vs.acoustic_sum[i, 0], q * vs.acoustic_sum[i, 1], q * vs.acoustic_sum[i, 2]
    return row


def acoustic_pair(vs, rho, j):
    """Implicit WCSPH: the neighbour's weights in ``(G q)_i``, ``(rho_j q_j, rho_j q_w)``: the first
    times ``V_j F_ij r_ij`` (``nb.pair_w``) is ``m_j q_j grad_i W_ij``, the second a wall's own
    change (``vs.wall_rate``; 0 on fluid rows), taken along the wall's normal only (the adjoint of its
    ``D_w``); zeros for the other records."""
    raise NotImplementedError("called from compiled code only")


@overload(acoustic_pair)
def _acoustic_pair_for(vs, rho, j):
    if not _is_acoustic(vs):
        def nothing(vs, rho, j):
            return 0.0, 0.0
        return nothing

    def pair(vs, rho, j):
        return rho[j] * vs.divergence[j], rho[j] * vs.wall_rate[j]
    return pair


def acoustic_preconditioner(kind, dt, vs, inverse):
    """The acoustic term into the Jacobi preconditioner ``inverse``: its diagonal's mean over the
    fluid rows, the same on every row. The grad-div term is singular (the divergence-free fields
    are its null space, eigenvalue 1 in ``B``) and its diagonal runs from the bulk's to 40x that
    at the free surface, where the kernel sum ``sum_j m_j grad W_ij`` is large: scaled row by row
    the null space's cluster at 1 spreads. Dense operators from mid-run states, PCG iterations to
    1e-6 from a random right-hand side (benchmarks/implicit_preconditioner.py): a dam break (450
    rows) at c0 dt / h = 1 / 2 / 4 took 77 / 144 / 261 with the row diagonal, 54 / 93 / 164 with
    the mean (as many as the viscous Jacobi alone or none); a J = 1e3 slump (256 rows, the run's
    dt x 0.5 / 1 / 2) 62 / 97 / 149 against 59 / 94 / 144 (the viscous Jacobi alone: 76 / 126 /
    189; none: 57 / 85 / 134, not taken because a solid's viscosity runs 1e4 above its melt's: 3D
    melting 23 / 33 with the mean, 27 / 39 with none)."""
    raise NotImplementedError("called from compiled code only")


@overload(acoustic_preconditioner)
def _acoustic_preconditioner_for(kind, dt, vs, inverse):
    if not _is_acoustic(vs):
        def nothing(kind, dt, vs, inverse):
            return None
        return nothing

    def add(kind, dt, vs, inverse):
        _add_acoustic_diagonal(kind, acoustic_shift(dt, vs), inverse)
    return add


def acoustic_shift(dt, vs):
    """Implicit WCSPH: the acoustic term's mean diagonal over the fluid rows, ``dt`` times its weight
    ``c0^2 dt / rho0^2`` (``vs.acoustic[0]``) times the mean (``vs.acoustic[1]``), which its Jacobi
    preconditioner and the coarse level take; 0 for the other records."""
    raise NotImplementedError("called from compiled code only")


@overload(acoustic_shift)
def _acoustic_shift_for(dt, vs):
    if not _is_acoustic(vs):
        def nothing(dt, vs):
            return 0.0
        return nothing

    def shift(dt, vs):
        return dt * vs.acoustic[0] * vs.acoustic[1]
    return shift


def picard_solves(vs):
    """The solves of this step's Picard loop: ``vs.picard_iterations``; implicit WCSPH's record
    sets it per step (``vs.picard_step``, :func:`acoustic_viscous_step`)."""
    raise NotImplementedError("called from compiled code only")


@overload(picard_solves)
def _picard_solves_for(vs):
    if not _is_acoustic(vs):
        def fixed(vs):
            return vs.picard_iterations
        return fixed

    def per_step(vs):
        return vs.picard_step[0]
    return per_step


def acoustic_viscous_step(ps, grid, nb, phys, vs, dt, log, weight, flow_dt):
    """Implicit WCSPH (``pressure_solver = "implicit_wcsph"``): the implicit viscous step with
    the acoustic term on (``weight = c0^2 dt / rho0^2``), ``vs.picard_iterations`` Picard solves
    (one where ``dt`` is below ``vs.picard_short`` times ``flow_dt``, the step the Courant and
    force limits allow: :data:`PICARD_SHORT_STEP`), then the continuity density with the
    new velocity, ``rho_i += dt D_i(v(t + dt))`` (:func:`acoustic_divergence`, the operator's
    own divergence: the pressure the next step reads is the one the solve assumed). Nothing for
    the other records (the spec asks for the implicit viscous step). Returns (True when the solve
    failed, the average compression ``max(rho_i - rho0, 0) / rho0`` of fluid rows)."""
    raise NotImplementedError("called from compiled code only")


@overload(acoustic_viscous_step)
def _acoustic_viscous_step_for(ps, grid, nb, phys, vs, dt, log, weight, flow_dt):
    if not _is_acoustic(vs):
        def nothing(ps, grid, nb, phys, vs, dt, log, weight, flow_dt):
            return False, 0.0
        return nothing

    def solve(ps, grid, nb, phys, vs, dt, log, weight, flow_dt):
        vs.acoustic[0] = weight
        vs.picard_step[0] = 1 if dt < vs.picard_short * flow_dt else vs.picard_iterations
        _implicit_walls(ps, nb, vs, weight * phys.rho0 * phys.rho0)
        failed = implicit_viscous_step(ps, grid, nb, phys, vs, dt, log)
        acoustic_divergence(ps, nb, vs, ps.vel, bool(True), vs.divergence)
        rho = ps.rho
        kind = ps.kind
        div = vs.divergence
        rho0 = phys.rho0
        compression = 0.0
        fluid = 0
        for i in range(rho.shape[0]):
            if kind[i] == FLUID:
                rho[i] += dt * div[i]
                compression += max(rho[i] - rho0, 0.0)
                fluid += 1
        return failed, compression / (rho0 * max(fluid, 1))
    return solve
