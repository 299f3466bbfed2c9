"""Incompressible pressure, matrix-free over the neighbour lists pass A builds; the time step is
set by the flow (a Courant number on the velocity), not by an artificial sound speed.

``pressure_solver = "isph"``: a projection with the compact pressure Laplacian (Cummins &
Rudman 1999, J. Comput. Phys. 152; Shao & Lo 2003) solved by Jacobi-preconditioned conjugate
gradients. (IISPH and DFSPH, by relaxed Jacobi, were removed: docs/numerics.md.) The step
bodies here are chosen by the pressure record's type in :mod:`sphflow.engine.stepper`.

ISPH, one step (the splitting as below: explicit forces, the implicit viscous step on the
velocity predicted with the previous pressure, then the projection)::

    free surface: m sum_j W_ij below free_surface_density of the full lattice's  -> p = p_s
    K p = b,   (K p)_i = sum_{j fluid} w_ij (p_i - p_j) + k_i (p_i - p_i(t - dt)),
               w_ij = -2 m_i m_j F_ij / rho0^2,  k_i = m_i / (rho0 c0^2 dt^2)
    b_i = m_i / (rho0 dt^2) [gamma (rho_sum_i rho0 / rho_lattice - rho0)   (in the band: max(., 0))
                             + dt sum_{j fluid} m_j F_ij (v*_i - v*_j) . r_ij]      divergence, compression
          + 2 m_i / (rho0 dt) sum_w m_w F_iw q_iw                                  walls (Neumann mirror)
          - 2 m_i / rho0^2 sum_{j free} m_j F_ij p_s,j                             free surface (Dirichlet)
          + 2 m_i / rho0 (sum_j m_j F_ij r_ij) . a^p_i(p(t - dt))                  first moment, lagged
    a^p_i = -B_i sum_j (m_j / rho0^2) (p_j - p_i + s_i) F_ij r_ij,   v(t + dt) = v* + dt a^p
    s_i = 0 in the free surface's band (a free-surface row or one with a free-surface neighbour), else 2 p_i

The walls' mirror ``p_i - p_w = rho0 q_iw / dt``, ``q = dt g . r_iw + min((v_i - v_w) . n, 0) (n . r_iw)``
(:func:`_mirror_rate`; ``g`` without its components along periodic axes): hydrostatic at rest,
and the normal approach stopped. ``p_s``, the
free-surface particles' pressure, puts ``p = 0`` half a spacing beyond them along the
gradient of a least-squares fit to their interior neighbours (:func:`surface_pressure`), from
the previous pressure, once a step: the same value in the solve and in the projection. The
first-moment term makes ``K`` exact for a linear pressure where the kernel is cut by the free
surface (the compact Laplacian is not), with the gradient of the previous pressure; ``B_i``
is Bonet & Lok's correction (the gradient of a linear field exact there too). Away from
the free surface the gradient takes the sum form (``s_i = 2 p_i``; ``B_i`` there is the
lattice's near-identity), the adjoint of the divergence in ``b``: the projection does no work
there. With the corrected difference form everywhere the 1 m x 2 m dam break gained 3.8 % of
its mechanical energy by 0.7 s and the a/10 dam break 4.7 %; with the sum form everywhere the
tank at rest did not stay at rest (the sum form is not exact where the kernel is cut). Together:
a hydrostatic pressure solves the discrete system exactly, and a tank at rest stays at rest
to round-off (tests/test_pressure_solver.py). ``k_i`` is an artificial compressibility on
the change of pressure (the scene's sound speed ``c0``): positive definite ``K`` also for
fluid with no free surface (channels), and robustness. ``gamma``
(``compression_relaxation``, 0.1) takes out a share of the measured density error (the kernel
sum against the lattice's) per step: both signs off the free surface's band, only the excess
in it (where the sum is short by the kernel's truncation). With the excess alone the fluid
expanded: in the dam_break scene at t = 0.24 s 24 % of the fluid had its sum within 3 % of the
lattice's (WCSPH 84 %) and the column at the back wall stood 27-31 % above Martin & Moyce's
at the last point (docs/stability.md; now 70 % and 8.6 %). The share is
scaled down by ``dt c0 / h`` at steps shorter than the acoustic time (a rate, not a share per
step: at a twelfth of a slump's force step the share per step rang); at 1 and 0.3 dam breaks
failed. The density tolerances are per Courant step (:func:`tolerance_share`). The pressure
is clamped at ``p >= 0`` (``pressure_clamp``).
The force limit counts the pressure acceleration (a wall impact ran away without).
Measured (benchmarks/results/pressure_solver.md, pressure_solver_notes.md): the three test
dam breaks (a/10, a/20, a/40) run to their end at Courant 0.05-0.2; the 1 m x 2 m column of
the peers' benchmark in 0.48 of SPlisHSPlasH DFSPH's wall time. Known shortfall: a
viscoplastic slump's deposit depends on the step and does not converge in it to WCSPH's (a
J = 1e3 column at H/dx = 10: 5.89 / 6.15 cm high at force factors 0.125 / 0.01, WCSPH 6.74);
the free surface takes ``p = 0`` (half a spacing out), where a traction-free one has
``p = S_nn`` (the viscous normal stress), and the corrected pressure gradient does not
balance the normal traction the viscous sums put on the surface rows (docs/benchmarks.md,
"ISPH at steps shorter than the Courant step").

``pressure_solver = "implicit_wcsph"``: WCSPH's Morris equation of state and continuity
density, with the pressure's change over the step implicit (backward Euler on the acoustic
pair), solved in the implicit viscous step's conjugate gradients
(:func:`sphflow.engine.implicit_viscosity.acoustic_viscous_step`); symplectic Euler, one step::

    pass A at x(t), v(t) (lists, |D|, eta);  p(t) = c0^2 (rho(t) - rho0)
    pass B with p = 0                                   -> a_np = g + AV
    v* = v(t) + dt a_np
    v(t + dt) = v* + dt [a_visc(v(t + dt)) - G p(t + dt) / rho0^2],
        p(t + dt) = p(t) + c0^2 dt D(v(t + dt))
    rho(t + dt) = rho(t) + dt D(v(t + dt));  x(t + dt) = x(t) + dt v(t + dt)

``G`` the symmetric-form gradient and ``D`` the continuity rate, adjoint in the mass inner
product. The wall rows take part as WCSPH's: their pressure is Adami's ``p_w(t)`` (from the
fluid's ``p(t)``) plus its change ``c0^2 dt D_w(v(t + dt))``, ``D_w`` the wall particle's own
continuity rate from its fluid neighbours, and a fluid row's ``D_i`` has WCSPH's single wall
term; the operator stays symmetric because the wall's change is an unknown of the same
grad-div term. At dt -> 0 this is WCSPH. The free surface is WCSPH's: traction-free through
the density, so the viscous normal stress is balanced as in WCSPH (where ISPH's split step
leaves it, above). Measured on the way (docs/benchmarks.md): with the wall's pressure held at
``p_w(t)`` a tank at rest stirred to 0.4 rho g H rms (the wall lags a step); with the walls as
the fluid's mirror (``p_w = p_i + rho0 g . (x_w - x_i)``, ``v_w = 2 u_w - v_i``: twice WCSPH's
wall term in ``D``, the version before) a J = 1e3 slump's deposit at dt -> 0 sat 3 % wider
than WCSPH's at H/dx 10.
The step: Courant, force (non-pressure acceleration, at least g) and thermal limits, no sound
or viscous limit; the density check of WCSPH applies.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from numba import types
from numba.extending import overload

from ._jit import jit, jit_inline, pjit, prange
from .cg import cg_apply, cg_direction, cg_start, cg_update, conjugate_gradients
from .boundary import mirror_body_force, wall_ghost_velocity, wall_pressure_adami2012
from .forces import (accelerations, correction_tensor, density_rate_and_gradient, minimum_image,
                                   pressure_morris1997, symmetric_cofactors)
from .implicit_viscosity import acoustic_viscous_step, viscous_step
from .kernels import kernel_shape
from .integrator import (_permute, _permute_rows, copy_fluid, drift, heat_step, kick, sort_by_cell,
                                      time_step)
from .arrays import FLUID


@pjit
def summation_density(ps, grid, nb, phys, sigma, rho_sum):
    """``rho_i = m_i W(0) + sum_j m_j W_ij`` on fluid rows, walls included (their mass is the
    fluid's: the same lattice); 0 on wall rows. ``sigma`` is the kernel normalisation."""
    pos = ps.pos
    mass = ps.mass
    kind = ps.kind
    nbr = nb.nbr
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    h = phys.h
    kid = phys.kernel_id
    dim = phys.dim
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    inv_h = 1.0 / h
    w0 = kernel_shape(kid, dim, 0.0)
    for i in prange(pos.shape[0]):
        if kind[i] != FLUID:
            rho_sum[i] = 0.0
            continue
        s = mass[i] * w0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                       px, py, pz, lx, ly, lz)
            s += mass[j] * kernel_shape(kid, dim, math.sqrt(rx * rx + ry * ry + rz * rz) * inv_h)
        rho_sum[i] = sigma * s


@pjit
def _compression(rho_sum, kind, inv_lattice):
    """The compression the summation density shows, ``max(rho_sum_i / rho_lattice - 1, 0)`` over
    fluid rows: (largest, sum)."""
    largest = 0.0
    total = 0.0
    for i in prange(rho_sum.shape[0]):
        if kind[i] == FLUID:
            c = max(rho_sum[i] * inv_lattice - 1.0, 0.0)
            largest = max(largest, c)
            total += c
    return largest, total


@pjit
def free_surface(rho_sum, kind, threshold, rho0, rho, p, free):
    """Flag the free surface, ``rho_sum < threshold`` (the kernel sum short of the lattice's):
    those rows take ``p = 0`` and ``rho = rho0`` (ISPH's Dirichlet condition, Shao & Lo 2003);
    without it the continuity density keeps the top row full and the symmetric pressure
    force lifts it off the fluid, or tension holds a splash."""
    for i in prange(rho_sum.shape[0]):
        if kind[i] == FLUID and rho_sum[i] < threshold:
            free[i] = 1.0
            p[i] = 0.0
            rho[i] = rho0
        else:
            free[i] = 0.0


@jit
def _mirror_rate(gx, gy, gz, dt, vel, v_start, to_surface, i, j, rx, ry, rz):
    """ISPH's wall condition for fluid ``i`` and wall ``j``: ``p_i - p_w = rho0 q / dt`` with
    ``q = dt g . r_iw + min((v_i(t) - v_w) . n, 0) (n . r_iw)``: the body force (Adami et al.'s
    hydrostatic mirror; exact at rest) and the approach along the wall normal ``n``
    (``to_surface``; all of ``v_i(t) - v_w`` where the wall particle has no surface in reach)
    to be stopped in this step. Gliding along the wall and leaving it are not resisted: with
    the whole relative velocity the mirror braked a dam-break surge on the floor by a
    fraction of its speed every step. Not the fluid's other forces: with the implicit viscous
    step's no-slip reaction in it, the mirror's pressure cancelled that reaction and a viscous
    block's bottom row slid out along the floor (0.8 dx in 0.3 s, against 0.5 dx for the top
    corners with WCSPH)."""
    q = dt * (gx * rx + gy * ry + gz * rz)
    ux = v_start[i, 0] - vel[j, 0]
    uy = v_start[i, 1] - vel[j, 1]
    uz = v_start[i, 2] - vel[j, 2]
    sx = to_surface[j, 0]
    sy = to_surface[j, 1]
    sz = to_surface[j, 2]
    s2 = sx * sx + sy * sy + sz * sz
    if s2 == 0.0:
        return q + ux * rx + uy * ry + uz * rz
    un = ux * sx + uy * sy + uz * sz
    if un < 0.0:
        q += un * (sx * rx + sy * ry + sz * rz) / s2
    return q


@pjit
def pressure_acceleration(ps, grid, nb, phys, p, v_start, kc, inv_dt, free, ap):
    """``a^p`` of fluid rows from the pressures ``p``; 0 on walls. In the free surface's band
    (``free`` rows and their neighbours) the difference form ``-B_i sum_j V_j (p_j - p_i) grad W_ij
    / rho0`` (exact for a linear pressure where the kernel is cut; the sum form pushes such a row
    outward); elsewhere the sum form ``-B_i sum_j V_j (p_i + p_j) grad W_ij / rho0``, the adjoint
    of the divergence (no work), the walls by the projection's Neumann mirror unclamped (:func:`_mirror_rate`,
    ``v_start`` the velocity at the start of the step; its hydrostatic continuation above the
    surface has the right slope), with Bonet & Lok's correction ``B_i`` (``kc``): the gradient of a
    linear pressure exact also where the kernel is cut (the free surface's top rows, corners)."""
    pos = ps.pos
    mass = ps.mass
    kind = ps.kind
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    rho0 = phys.rho0
    gravity = phys.gravity
    vel = ps.vel
    to_surface = ps.to_surface
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    mgx, mgy, mgz = mirror_body_force(gravity, px, py, pz)
    lx = length[0]
    ly = length[1]
    lz = length[2]
    inv_rho0_2 = 1.0 / (rho0 * rho0)
    for i in prange(pos.shape[0]):
        if kind[i] != FLUID:
            ap[i, 0] = 0.0
            ap[i, 1] = 0.0
            ap[i, 2] = 0.0
            continue
        pi = p[i]
        ax = 0.0
        ay = 0.0
        az = 0.0
        # the difference form's sum and the kernel gradient's (-sum_j V_j grad W_ij / rho0): the sum
        # form (the divergence's adjoint: no work) adds 2 p_i times the latter where the kernel is
        # complete; in the free surface's band the corrected difference form (exact for a linear pressure)
        band = free[i] != 0.0
        wx = 0.0
        wy = 0.0
        wz = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                       px, py, pz, lx, ly, lz)
            if kind[j] == FLUID:
                dp = p[j] - pi
                band = band or free[j] != 0.0
            else:
                dp = -rho0 * inv_dt * _mirror_rate(mgx, mgy, mgz, 1.0 / inv_dt, vel, v_start, to_surface,
                                                  i, j, rx, ry, rz)
            c = -mass[j] * inv_rho0_2 * nbr_f[i, k]
            ax += c * dp * rx
            ay += c * dp * ry
            az += c * dp * rz
            wx += c * rx
            wy += c * ry
            wz += c * rz
        if not band:
            ax += 2.0 * pi * wx
            ay += 2.0 * pi * wy
            az += 2.0 * pi * wz
        ap[i, 0] = kc[i, 0] * ax + kc[i, 3] * ay + kc[i, 4] * az
        ap[i, 1] = kc[i, 3] * ax + kc[i, 1] * ay + kc[i, 5] * az
        ap[i, 2] = kc[i, 4] * ax + kc[i, 5] * ay + kc[i, 2] * az


@pjit
def gradient_correction(ps, grid, nb, phys, kc):
    """ISPH: Bonet & Lok's ``B_i`` (:func:`sphflow.engine.forces.correction_tensor`) of fluid rows over
    all their neighbours, walls included (the Neumann mirror gives them a pressure), with
    ``V_j = m_j / rho0``; the identity on wall rows."""
    pos = ps.pos
    mass = ps.mass
    kind = ps.kind
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    rho0 = phys.rho0
    dim = phys.dim
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    for i in prange(pos.shape[0]):
        if kind[i] != FLUID:
            kc[i, 0] = 1.0
            kc[i, 1] = 1.0
            kc[i, 2] = 1.0
            kc[i, 3] = 0.0
            kc[i, 4] = 0.0
            kc[i, 5] = 0.0
            continue
        mxx = 0.0
        myy = 0.0
        mzz = 0.0
        mxy = 0.0
        mxz = 0.0
        myz = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                       px, py, pz, lx, ly, lz)
            c = -mass[j] / rho0 * nbr_f[i, k]
            mxx += c * rx * rx
            myy += c * ry * ry
            mzz += c * rz * rz
            mxy += c * rx * ry
            mxz += c * rx * rz
            myz += c * ry * rz
        if dim == 2:
            mzz = 1.0
        bxx, byy, bzz, bxy, bxz, byz = correction_tensor(mxx, myy, mzz, mxy, mxz, myz, dim)
        kc[i, 0] = bxx
        kc[i, 1] = byy
        kc[i, 2] = bzz
        kc[i, 3] = bxy
        kc[i, 4] = bxz
        kc[i, 5] = byz


@jit
def _solve_sym3(axx, ayy, azz, axy, axz, ayz, bx, by, bz):
    """``A^-1 b`` for a symmetric 3x3 ``A`` (:func:`sphflow.engine.forces.symmetric_cofactors`);
    (0, 0, 0, False) when ``A`` is (nearly) singular."""
    cxx, cyy, czz, cxy, cxz, cyz, det = symmetric_cofactors(axx, ayy, azz, axy, axz, ayz)
    scale = axx * ayy * azz
    if not (abs(det) > 1e-6 * abs(scale)) or scale == 0.0:
        return 0.0, 0.0, 0.0, False
    inv = 1.0 / det
    return ((cxx * bx + cxy * by + cxz * bz) * inv, (cxy * bx + cyy * by + cyz * bz) * inv,
            (cxz * bx + cyz * by + czz * bz) * inv, True)


@pjit
def surface_pressure(ps, grid, nb, phys, free, p, depth, p_surf):
    """ISPH: the pressure of free-surface rows (``p_surf``; 0 on other rows). The surface, where
    ``p = 0``, lies ``depth`` (half a particle spacing) beyond the particle along the pressure
    gradient, so ``p_s = depth |grad p|``, with the gradient of the kernel-weighted linear
    least-squares fit to its interior fluid neighbours (exact for a linear pressure, by a wall
    too); capped at the neighbours' weighted mean ``p_bar``. Where the fit is singular (fewer
    than dim + 1 neighbours in general position): ``p_bar depth / (depth + D)``, the line to
    zero from the neighbours' mean a distance ``D`` inside. ``p = 0`` at the particle itself
    put the surface half a spacing too deep (a tank's pressure 0.3 rho g dx low everywhere,
    its top rows pushed up)."""
    pos = ps.pos
    kind = ps.kind
    nbr = nb.nbr
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    h = phys.h
    kid = phys.kernel_id
    dim = phys.dim
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    inv_h = 1.0 / h
    for i in prange(pos.shape[0]):
        p_surf[i] = 0.0
        if kind[i] != FLUID or free[i] == 0.0:
            continue
        sw = 0.0
        sp = 0.0
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            if kind[j] != FLUID or free[j] != 0.0:
                continue
            rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                       px, py, pz, lx, ly, lz)
            w = kernel_shape(kid, dim, math.sqrt(rx * rx + ry * ry + rz * rz) * inv_h)
            sw += w
            sp += w * p[j]
            sx += w * rx
            sy += w * ry
            sz += w * rz
        if sw <= 0.0:
            continue
        p_bar = max(sp / sw, 0.0)
        # x_i - x_bar
        ox = sx / sw
        oy = sy / sw
        oz = sz / sw
        cxx = 0.0
        cyy = 0.0
        czz = 0.0
        cxy = 0.0
        cxz = 0.0
        cyz = 0.0
        bx = 0.0
        by = 0.0
        bz = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            if kind[j] != FLUID or free[j] != 0.0:
                continue
            rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                       px, py, pz, lx, ly, lz)
            w = kernel_shape(kid, dim, math.sqrt(rx * rx + ry * ry + rz * rz) * inv_h)
            # x_j - x_bar = (x_i - x_bar) - r_ij
            ex = ox - rx
            ey = oy - ry
            ez = oz - rz
            dp = p[j] - sp / sw
            cxx += w * ex * ex
            cyy += w * ey * ey
            czz += w * ez * ez
            cxy += w * ex * ey
            cxz += w * ex * ez
            cyz += w * ey * ez
            bx += w * dp * ex
            by += w * dp * ey
            bz += w * dp * ez
        if dim == 2:
            czz = cxx + cyy
            cxz = 0.0
            cyz = 0.0
            bz = 0.0
        gx, gy, gz, ok = _solve_sym3(cxx, cyy, czz, cxy, cxz, cyz, bx, by, bz)
        if ok:
            p_surf[i] = min(depth * math.sqrt(gx * gx + gy * gy + gz * gz), p_bar)
        else:
            p_surf[i] = p_bar * depth / (depth + math.sqrt(ox * ox + oy * oy + oz * oz))


@pjit
def ppe_diagonal(ps, nb, phys, free, stiff, diag):
    """ISPH: the diagonal ``K_ii = sum_{j fluid} w_ij`` of the compact pressure Laplacian on
    unknown rows (fluid, not free surface), ``w_ij = -2 m_i m_j F_ij / rho0^2 >= 0``; 0 elsewhere.
    A fluid row with no fluid neighbour joins the free surface (``p = 0``): the fluid does
    not determine its pressure."""
    mass = ps.mass
    kind = ps.kind
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    rho0 = phys.rho0
    inv_rho0_2 = 1.0 / (rho0 * rho0)
    for i in prange(mass.shape[0]):
        if kind[i] != FLUID or free[i] != 0.0:
            diag[i] = 0.0
            continue
        d = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            if kind[j] == FLUID:
                d -= 2.0 * mass[j] * nbr_f[i, k]
        d *= mass[i] * inv_rho0_2
        if d <= 0.0:
            free[i] = 1.0
            d = 0.0
        else:
            d += stiff * mass[i]
        diag[i] = d


@pjit
def ppe_source(ps, grid, nb, phys, free, p_surf, ap, v_start, rho_sum, to_rho0, relax, dt, b):
    """ISPH: the right-hand side of ``K p = b`` on unknown rows (0 elsewhere; the module
    docstring has the formula), ``ps.vel`` = v* on fluid rows and the wall's own velocity on
    wall rows: the compression ``relax max(rho_sum to_rho0 - rho0, 0)`` (the kernel sum's
    excess over the lattice's) and the divergence of v* over fluid neighbours, the walls'
    mirror (:func:`_mirror_rate`) and the free-surface neighbours' pressures ``p_surf`` moved
    to the right, and the first-moment term with the lagged pressure acceleration ``ap``."""
    pos = ps.pos
    vel = ps.vel
    mass = ps.mass
    kind = ps.kind
    to_surface = ps.to_surface
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    rho0 = phys.rho0
    gravity = phys.gravity
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    mgx, mgy, mgz = mirror_body_force(gravity, px, py, pz)
    lx = length[0]
    ly = length[1]
    lz = length[2]
    for i in prange(pos.shape[0]):
        if kind[i] != FLUID or free[i] != 0.0:
            b[i] = 0.0
            continue
        div = 0.0
        wall = 0.0
        dirichlet = 0.0
        band = False
        m1x = 0.0
        m1y = 0.0
        m1z = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                       px, py, pz, lx, ly, lz)
            mf = mass[j] * nbr_f[i, k]
            m1x += mf * rx
            m1y += mf * ry
            m1z += mf * rz
            if kind[j] == FLUID:
                div += mf * ((vel[i, 0] - vel[j, 0]) * rx + (vel[i, 1] - vel[j, 1]) * ry + (vel[i, 2] - vel[j, 2]) * rz)
                if free[j] != 0.0:
                    dirichlet += mf * p_surf[j]
                    band = True
            else:
                wall += mf * _mirror_rate(mgx, mgy, mgz, dt, vel, v_start, to_surface, i, j, rx, ry, rz)
        # the first-moment term: sum_j w_ij (x_j - x_i) . grad p with the lagged gradient
        # -rho0 a^p (zero where the kernel is complete, walls counted by their mirror)
        first = 2.0 * mass[i] / rho0 * (m1x * ap[i, 0] + m1y * ap[i, 1] + m1z * ap[i, 2])
        # the density error taken out: both signs off the free surface's band, only compression in it
        # (where the kernel sum is short of the lattice's by truncation, not by expansion)
        error = rho_sum[i] * to_rho0 - rho0
        if band:
            error = max(error, 0.0)
        b[i] = (mass[i] / (rho0 * dt * dt) * (relax * error + dt * div) + 2.0 * mass[i] / (rho0 * dt) * wall
                - 2.0 * mass[i] / (rho0 * rho0) * dirichlet + first)


@pjit
def ppe_product(ps, nb, phys, free, stiff, x, out):
    """ISPH: ``out = K x``, ``(K x)_i = sum_{j fluid} w_ij (x_i - x_j)`` on unknown rows, 0 elsewhere
    (``x`` is 0 on free-surface and wall rows: a free-surface neighbour is the Dirichlet
    condition ``p = 0``; walls are in ``b``). ``K`` is symmetric (``w_ij = w_ji``) and positive
    definite where every connected patch of fluid touches the free surface."""
    mass = ps.mass
    kind = ps.kind
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    rho0 = phys.rho0
    scale = -2.0 / (rho0 * rho0)
    for i in prange(mass.shape[0]):
        if kind[i] != FLUID or free[i] != 0.0:
            out[i] = 0.0
            continue
        xi = x[i]
        s = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            if kind[j] == FLUID:
                s += mass[j] * nbr_f[i, k] * (xi - x[j])
        out[i] = scale * mass[i] * s + stiff * mass[i] * xi


@pjit
def _residual(b, kx, diag, free, kind, r, z):
    """``r = b - K x``, ``z = r / diag`` on unknown rows (0 elsewhere); returns ``r . z``."""
    rz = 0.0
    for i in prange(r.shape[0]):
        if kind[i] == FLUID and free[i] == 0.0 and diag[i] > 0.0:
            ri = b[i] - kx[i]
            r[i] = ri
            z[i] = ri / diag[i]
            rz += ri * z[i]
        else:
            r[i] = 0.0
            z[i] = 0.0
    return rz


@pjit
def _density_error(r, mass, kind, free, scale):
    """The density error the residual leaves, ``|r_i| dt^2 / m_i`` relative to rho0 (``scale`` =
    dt^2): returns its sum and largest value over unknown rows."""
    total = 0.0
    largest = 0.0
    for i in prange(r.shape[0]):
        if kind[i] == FLUID and free[i] == 0.0:
            e = abs(r[i]) * scale / mass[i]
            total += e
            largest = max(largest, e)
    return total, largest


@pjit
def _dot(a, b):
    s = 0.0
    for i in prange(a.shape[0]):
        s += a[i] * b[i]
    return s


@pjit
def _cg_update(alpha, d, q, p, r, z, diag):
    """``p += alpha d``, ``r -= alpha q``, ``z = r / diag``; returns ``r . z``."""
    rz = 0.0
    for i in prange(p.shape[0]):
        p[i] += alpha * d[i]
        ri = r[i] - alpha * q[i]
        r[i] = ri
        zi = ri / diag[i] if diag[i] > 0.0 else 0.0
        z[i] = zi
        rz += ri * zi
    return rz


@pjit
def _cg_direction(beta, z, d):
    for i in prange(d.shape[0]):
        d[i] = z[i] + beta * d[i]


@pjit
def _ppe_start(p, kind, free, p_min):
    """The warm start: the previous pressure on unknown rows (not below ``p_min``), 0 on
    free-surface and wall rows."""
    for i in prange(p.shape[0]):
        if kind[i] == FLUID and free[i] == 0.0:
            p[i] = max(p[i], p_min)
        else:
            p[i] = 0.0


@pjit
def _clamp(p, kind, p_min):
    for i in prange(p.shape[0]):
        if kind[i] == FLUID and p[i] < p_min:
            p[i] = p_min


@pjit
def _set_surface(p, p_surf, free):
    for i in prange(p.shape[0]):
        if free[i] != 0.0:
            p[i] = p_surf[i]


@pjit
def _add_compressibility(b, p_old, mass, kind, free, stiff):
    """``b += stiff m_i p_old`` on unknown rows: with ``stiff m_i`` on the diagonal, the
    compressibility term ``stiff m_i (p - p_old)``."""
    for i in prange(b.shape[0]):
        if kind[i] == FLUID and free[i] == 0.0:
            b[i] += stiff * mass[i] * p_old[i]


@jit_inline
def lagged_gradient(ps, grid, nb, phys, pv, dt):
    """ISPH: ``a^p`` of the pressure in ``ps.p`` (the previous step's) into ``pv.ap``, with the
    kernel correction ``pv.kc`` and the free surface's interpolated pressures (also written
    into ``ps.p``); ``ps.vel`` is the predicted velocity."""
    gradient_correction(ps, grid, nb, phys, pv.kc)
    surface_pressure(ps, grid, nb, phys, pv.free, ps.p, 0.5 * pv.spacing, pv.p_new)
    _set_surface(ps.p, pv.p_new, pv.free)
    pressure_acceleration(ps, grid, nb, phys, ps.p, pv.v_start, pv.kc, 1.0 / dt, pv.free, pv.ap)


@pjit
def advect_pressure(p, vel, ap, kind, free, rho0_dt, p_min):
    """ISPH: the solved pressure carried to where the drift takes each unknown row,
    ``p_i += dt v_i(t + dt) . grad p = -rho0 dt v_i . a^p_i``: the next step's warm start (and the
    frame's pressure) at ``x(t + dt)``. Kept on the particle instead, a particle moved up by
    ``delta`` keeps ``rho0 g delta`` too much pressure, which the solve's density tolerance does not
    see (it makes no iteration at rest), and a tank at rest grew a mode from round-off at 0.5
    sqrt(g / dx) (docs/stability.md). Not below ``p_min`` (the clamp)."""
    for i in prange(p.shape[0]):
        if kind[i] == FLUID and free[i] == 0.0:
            p[i] = max(p[i] - rho0_dt * (vel[i, 0] * ap[i, 0] + vel[i, 1] * ap[i, 1] + vel[i, 2] * ap[i, 2]), p_min)


@jit_inline
def tolerance_share(dt, courant, h, vmax, gmag):
    """ISPH: the share ``dt / dt_C`` (at most 1) of the Courant step ``dt_C = courant h / max(|v|max,
    sqrt(g h))`` a step of ``dt`` is; the density tolerances are per Courant step. The density
    error the residual leaves scales as dt^2, so at steps far shorter than the Courant step (force-
    or viscous-limited) the warm start met a per-step tolerance untouched: a viscoplastic column
    at a twelfth of its default force step kept its first pressure for the whole run
    (0 iterations a step, bottom pressure 0.77 rho g H against WCSPH's 0.44 after 0.01 s)."""
    speed = max(vmax, math.sqrt(gmag * h))
    if speed <= 0.0:
        return 1.0
    return min(1.0, dt * speed / (courant * h))


class PoissonOperator(NamedTuple):
    """ISPH's pressure system ``K p = b`` for :func:`sphflow.engine.cg.conjugate_gradients`: Jacobi-
    preconditioned, stopped when the mean density error the residual leaves (``|r_i| dt^2 / m_i``
    over the unknown rows) is below ``tolerance`` and the largest below ``max_error``."""

    ps: object
    nb: object
    phys: object
    free: object  # (n,) 1 on free-surface rows (known pressures)
    stiff: float  # the artificial compressibility's m_i factor
    diag: object  # (n,) the operator's diagonal
    b: object  # (n,) right-hand side
    x: object  # (n,) the pressure, solved in place
    r: object
    z: object
    d: object
    q: object
    scale: float  # dt^2 (residual -> density error)
    inv_count: float  # 1 / fluid rows
    tolerance: float
    max_error: float


def _is_poisson_operator(op) -> bool:
    return isinstance(op, types.BaseNamedTuple) and op.instance_class is PoissonOperator


@jit_inline
def _poisson_converged(op):
    total, largest = _density_error(op.r, op.ps.mass, op.ps.kind, op.free, op.scale)
    error = total * op.inv_count
    return error <= op.tolerance and largest <= op.max_error, error


@overload(cg_start)
def _poisson_start(op):
    if not _is_poisson_operator(op):
        return None

    def start(op):
        # r = b - K x (q holds K x), z = M^-1 r
        rz = _residual(op.b, op.q, op.diag, op.free, op.ps.kind, op.r, op.z)
        done, error = _poisson_converged(op)
        for i in range(op.d.shape[0]):
            op.d[i] = op.z[i]
        return rz, done, error
    return start


@overload(cg_apply)
def _poisson_apply(op):
    if not _is_poisson_operator(op):
        return None

    def apply(op):
        ppe_product(op.ps, op.nb, op.phys, op.free, op.stiff, op.d, op.q)
        return _dot(op.d, op.q)
    return apply


@overload(cg_update)
def _poisson_update(op, alpha):
    if not _is_poisson_operator(op):
        return None

    def update(op, alpha):
        rz = _cg_update(alpha, op.d, op.q, op.x, op.r, op.z, op.diag)
        done, error = _poisson_converged(op)
        return rz, done, error
    return update


@overload(cg_direction)
def _poisson_direction(op, beta):
    if not _is_poisson_operator(op):
        return None

    def direction(op, beta):
        _cg_direction(beta, op.z, op.d)
    return direction


@jit_inline
def project(ps, grid, nb, phys, pv, dt, fluid_count, share):
    """ISPH projection (module docstring): solve ``K p = b`` by Jacobi-preconditioned conjugate
    gradients from the previous pressure, until the average density error the residual leaves
    is below ``pv.tolerance`` and the largest below ``pv.max_error`` (``fluid_count`` fluid
    rows), at most ``pv.max_iterations``; clamp at ``pv.p_min``; leave ``a^p`` (the Neumann wall
    mirror) in ``pv.ap``. ``ps.vel`` is v*. ``share`` (at most 1) scales both tolerances: the
    step's share of a Courant step (:func:`tolerance_share`). Returns (iterations, average
    density error reached)."""
    kind = ps.kind
    free = pv.free
    diag = pv.diag
    b = pv.rho_star
    p = ps.p
    r = pv.cg[0]
    z = pv.cg[1]
    d = pv.cg[2]
    q = pv.cg[3]
    # the artificial compressibility m_i / (rho0 c0^2 dt^2) on the change of pressure from the
    # warm start (the scene's sound speed): K stays positive definite where a patch of fluid
    # has no free surface, and a solve to a tight tolerance no longer threw a corner of a
    # dam break apart; at rest it changes nothing
    stiff = 1.0 / (phys.rho0 * phys.c0 * phys.c0 * dt * dt)
    ppe_diagonal(ps, nb, phys, free, stiff, diag)
    lagged_gradient(ps, grid, nb, phys, pv, dt)
    # the compression is taken out at most at the rate relax per acoustic time h / c0: as a share
    # per step it was an integral gain of relax / dt on the pressure (through the compressibility
    # term), and at steps far below h / c0 the pressure rang and threw particles out
    relax = pv.compression_relaxation * min(1.0, dt * phys.c0 / phys.h)
    ppe_source(ps, grid, nb, phys, free, pv.p_new, pv.ap, pv.v_start, pv.rho_sum, phys.rho0 / pv.lattice_density,
               relax, dt, b)
    _ppe_start(p, kind, free, -math.inf)
    _add_compressibility(b, p, ps.mass, kind, free, stiff)
    ppe_product(ps, nb, phys, free, stiff, p, q)
    op = PoissonOperator(ps, nb, phys, free, stiff, diag, b, p, r, z, d, q, dt * dt, 1.0 / max(fluid_count, 1),
                         share * pv.tolerance, share * pv.max_error)
    it, error = conjugate_gradients(op, pv.max_iterations)
    _clamp(p, kind, pv.p_min)
    _set_surface(p, pv.p_new, free)
    pressure_acceleration(ps, grid, nb, phys, p, pv.v_start, pv.kc, 1.0 / dt, free, pv.ap)
    return it, error


@pjit
def _zero_pressure(p, keep):
    """``keep = p`` and ``p = 0`` (the non-pressure pass B)."""
    for i in prange(p.shape[0]):
        keep[i] = p[i]
        p[i] = 0.0


@pjit
def _restore_pressure(p, keep, kind):
    """The previous pressure back on fluid rows (the warm start and the lagged gradient)."""
    for i in prange(p.shape[0]):
        p[i] = keep[i] if kind[i] == FLUID else 0.0


@jit_inline
def _pass_a(ps, grid, nb, phys, ctl, log, last):
    """The incompressible steps' pass A at ``x(t), v(t)``: the walls' ghost velocities, the
    neighbour lists, ``|D|`` and ``eta``; returns the largest neighbour count (logged)."""
    wall_ghost_velocity(ps, grid, nb, phys, ps.vel)
    largest = density_rate_and_gradient(ps, grid, nb, phys, ctl.gradient_always or last)
    log.largest_neighbours[0] = largest
    return largest


@jit_inline
def isph_body(ps, grid, nb, phys, heat, ctl, vs, pv, log, dt, last, implicit, vmax, gmag, fluid_count):
    """One ISPH step from ``x(t), v(t)`` to ``v(t + dt)`` (the drift is the stepper's): pass A,
    the free surface, heat, the non-pressure forces, the implicit viscous step on the velocity
    predicted with the previous pressure (an incremental splitting: on ``v(t) + dt g`` alone it
    took up part of the weight through the no-slip walls in every step, a tank at rest holding
    41 % of its weight by viscosity at eta = 100 Pa s), then the projection. Returns (the largest
    neighbour count, whether the viscous solve failed); a count above the lists' capacity stops it
    before anything is changed but the rates."""
    vel = ps.vel
    acc = ps.acc
    kind = ps.kind
    largest = _pass_a(ps, grid, nb, phys, ctl, log, last)
    if largest > nb.nbr.shape[1]:
        return largest, False
    # the free surface by the kernel sum; the sum also measures compression
    summation_density(ps, grid, nb, phys, pv.kernel_sigma, pv.rho_sum)
    # the compression the last step left (the step's result: the positions after its drift), as
    # SPlisHSPlasH's DFSPH measures its own: the largest and the mean over the fluid
    largest_c, total_c = _compression(pv.rho_sum, kind, 1.0 / pv.lattice_density)
    log.compression[0] = max(log.compression[0], largest_c)
    log.compression[1] = max(log.compression[1], total_c / max(fluid_count, 1))
    free_surface(pv.rho_sum, kind, pv.free_surface * pv.lattice_density, phys.rho0, ps.rho, ps.p, pv.free)
    heat_step(heat, ps, grid, nb, dt)
    # non-pressure forces (the pressure zeroed for pass B, the previous one kept aside)
    _zero_pressure(ps.p, pv.p_new)
    accelerations(ps, grid, nb, phys, not implicit)
    _restore_pressure(ps.p, pv.p_new, kind)
    if implicit:
        copy_fluid(vel, ps.vel_old, kind)
    copy_fluid(vel, pv.v_start, kind)
    kick(vel, acc, kind, dt)
    failed = False
    if implicit:
        lagged_gradient(ps, grid, nb, phys, pv, dt)
        kick(vel, pv.ap, kind, dt)
        failed = viscous_step(ps, grid, nb, phys, vs, dt, log)
        kick(vel, pv.ap, kind, -dt)
    share = tolerance_share(dt, pv.courant, phys.h, vmax, gmag)
    iterations, err = project(ps, grid, nb, phys, pv, dt, fluid_count, share)
    log.pressure_solves[0] += 1
    log.pressure_iterations[0] += iterations
    log.pressure_error[0] = max(log.pressure_error[0], err)
    kick(vel, pv.ap, kind, dt)
    advect_pressure(ps.p, vel, pv.ap, kind, pv.free, phys.rho0 * dt, pv.p_min)
    # the force limit on the total acceleration: an impact's pressure too (without, a dam-break
    # surge hitting the far wall ran away: the pressure that stops the approach in one step
    # grows as the step shrinks with the speed it causes)
    kick(acc, pv.ap, kind, 1.0)
    return largest, failed


@jit_inline
def implicit_wcsph_body(ps, grid, nb, phys, heat, ctl, vs, pv, log, dt, last, vmax, amax, gmag):
    """One implicit WCSPH step (module docstring): pass A at ``x(t), v(t)``, pass B without
    pressure, then the viscous and acoustic solve with the whole pressure
    ``p(t) + c0^2 dt D(v(t + dt))`` (backward Euler). ``ps.p`` holds ``p(t)`` on fluid rows (the
    step before, or the start's evaluate, set it from rho). Returns as :func:`isph_body`."""
    vel = ps.vel
    acc = ps.acc
    kind = ps.kind
    rho0 = phys.rho0
    c0 = phys.c0
    h = phys.h
    largest = _pass_a(ps, grid, nb, phys, ctl, log, last)
    if largest > nb.nbr.shape[1]:
        return largest, False
    heat_step(heat, ps, grid, nb, dt)
    _zero_pressure(ps.p, pv.p_new)
    accelerations(ps, grid, nb, phys, bool(False))
    _restore_pressure(ps.p, pv.p_new, kind)
    wall_pressure_adami2012(ps, grid, nb, phys)  # the walls' p(t), from the fluid's
    copy_fluid(vel, ps.vel_old, kind)
    kick(vel, acc, kind, dt)
    # the step the flow allows (Courant and force limits): the Picard loop's second solve only
    # where dt is not far below it
    flow_dt, _ = time_step(vmax, amax, 0.0, h, c0, rho0, pv.courant, False, gmag, ctl.visc_factor,
                           ctl.force_factor, math.inf, False)
    failed, compression = acoustic_viscous_step(ps, grid, nb, phys, vs, dt, log, c0 * c0 * dt / (rho0 * rho0),
                                                flow_dt)
    pressure_morris1997(ps.rho, kind, rho0, c0, ps.p)  # p(t + dt): the frames' and the next step's
    log.pressure_solves[0] += 1
    log.pressure_error[0] = max(log.pressure_error[0], compression)
    return largest, failed


@jit_inline
def incompressible_end(ps, grid, nb, phys, sort_args, dt, implicit_on):
    """The drift ``x(t + dt) = x(t) + dt v(t + dt)`` and the cell sort, the previous pressure
    (the warm start) and the non-pressure acceleration carried with it; returns the row of a
    particle the sort found outside the domain, or -1."""
    drift(ps.pos, ps.vel, dt, grid.lo, grid.length, grid.periodic)
    row = sort_by_cell(grid, nb, ps.pos, ps.kind, sort_args[0], sort_args[1], sort_args[2], sort_args[3],
                       sort_args[4], sort_args[5], phys.heat_on, implicit_on)
    if row >= 0:
        return row
    _permute(ps.p, nb.order, nb.scratch_f)
    _permute_rows(ps.acc, nb.order, nb.scratch_vec)
    return -1
