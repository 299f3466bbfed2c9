"""The pair loop of a step: density rate, deformation tensor and accelerations.

Notation: ``r_ij = x_i - x_j``, ``V_j = m_j / rho_j``, ``grad_i W_ij = F_ij r_ij`` with
``F_ij = sigma_d h^-(d+2) g(q)`` (see :mod:`sphflow.kernels`). Both passes are parallel
gathers: particle ``i`` sums over its own neighbours and writes only its own rows.
Pass A (:func:`density_rate_and_gradient`) searches the cells and keeps each fluid
particle's neighbours and ``F_ij``; pass B (:func:`accelerations`) walks those lists, which
was measured 5x cheaper than a second cell search. The equations (Paiva et al., after
Monaghan 2005)::

    drho_i/dt  = rho_i sum_j V_j (v_i - v_j) . grad_i W_ij                  continuity
    (grad v)_i = sum_j V_j (v_j - v_i) (x) grad_i W_ij                      velocity gradient
    D_i = grad v + grad v^T,   |D_i| = sqrt(tr(D_i D_i) / 2),   S_i = eta(|D_i|) D_i
    dv_i/dt = g - sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2) grad_i W_ij           pressure
              + sum_j m_j / (rho_i rho_j) (S_i + S_j) . grad_i W_ij           stress divergence

or, with ``viscous_scheme = morris``, the Morris, Fox & Zhu (1997) eq. (8) laminar term
``sum_j m_j (eta_i + eta_j) (r_ij . grad_i W_ij) / (rho_i rho_j r_ij^2) v_ij``, which is
``sum_j m_j (eta_i + eta_j) F_ij v_ij / (rho_i rho_j)`` here: Morris's ``0.01 h^2``
regulariser guards a division that this form of the gradient does not have (it alone
cost 1.5 % of the effective viscosity at h = 3 dx).
Optional numerical terms: Monaghan (1992) artificial viscosity and Molteni & Colagrossi
(2009) density diffusion. With a heat model, :func:`heat_rates` walks the same lists for
``dT/dt`` (a separate pass, so isothermal runs carry no heat code in pass B).
Wall particles enter with their Adami et al. (2012) pressure and density and their ghost
velocity (:mod:`sphflow.boundary`); continuity sees their prescribed velocity (no
penetration), the viscous terms their ghost velocity (no slip).
"""

from __future__ import annotations

import math


from sphflow._jit import jit, pjit, prange
from sphflow.boundary import fluid_in_reach
from sphflow.kernels import kernel_gradient_shape
from sphflow.particles import FLUID
from sphflow.rheology import ISOTHERMAL, viscosity_at

# viscous schemes
STRESS_TENSOR = 0  # the seed's divergence of S = eta D
MORRIS = 1  # Morris et al. (1997) laminar term: div(eta grad v)
MORRIS_FULL = 2  # Morris term plus the nested divergence of eta (grad v)^T: the full div(eta D)
VISCOUS_SCHEMES = {"stress_tensor": STRESS_TENSOR, "morris": MORRIS, "morris_full": MORRIS_FULL}

# Smoothing lengths in the usual convention are half the support radius; the
# artificial viscosity and density diffusion formulas are written on it.
_H_STD = 0.5


@pjit
def density_rate_and_gradient(ps, grid, nb, phys, gradient):
    """Pass A: the neighbour search, ``drho/dt`` of fluid rows and the deformation tensor
    (records of :mod:`sphflow.state`: particles, grid, neighbours, physics).

    The viscosity is the law at each particle's temperature ``temp`` when ``thermal``
    makes it temperature dependent (:func:`sphflow.rheology.viscosity_at`).

    Fluid rows store their neighbours ``j`` and ``F_ij`` in ``nbr``/``nbr_f`` (``nbr_n``
    counts them, also beyond the capacity) for pass B. With ``gradient``, every row gets
    ``|D|``, ``eta(|D|)``, ``S = eta D``, ``T = eta (grad v)^T`` (row-major, for the
    ``morris_full`` scheme) and the vorticity (walls from their ghost velocities, skipped with zeros where
    no fluid is in reach of their cell, and ``eta = 0`` where none is within ``h``: no
    pair reads them, and the largest viscosity must not count them); without, ``eta`` is
    the law at zero shear (constant-viscosity runs between frames).
    Returns the largest neighbour count, so the caller can grow the lists.
    """
    pos = ps.pos
    vel = ps.vel
    vvisc = ps.vvisc
    rho = ps.rho
    mass = ps.mass
    kind = ps.kind
    temp = ps.temp
    drho = ps.drho
    stress = ps.stress
    stress_t = ps.stress_t
    eta = ps.eta
    shear_rate = ps.shear_rate
    vorticity = ps.vorticity
    cell_of = nb.cell_of
    cell_start = nb.cell_start
    fluid_before = nb.fluid_before
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    run_first = grid.run_first
    run_last = grid.run_last
    run_shift = grid.run_shift
    run_count = grid.run_count
    h = phys.h
    grad_sigma = phys.grad_sigma
    kid = phys.kernel_id
    dim = phys.dim
    law = phys.law_id
    law_params = phys.law_params
    thermal = phys.thermal
    c0 = phys.c0
    diffusion = phys.diffusion
    n = pos.shape[0]
    h2 = h * h
    inv_h = 1.0 / h
    capacity = nbr.shape[1]
    diff_coef = 2.0 * diffusion * _H_STD * h * c0
    isothermal = thermal[0] == ISOTHERMAL
    eta_rest = viscosity_at(law, law_params, thermal, 0.0, 0.0) if isothermal else 0.0
    largest = 0
    for i in prange(n):
        fluid_i = kind[i] == FLUID
        nbr_n[i] = 0
        if not gradient:
            eta[i] = eta_rest if isothermal else viscosity_at(law, law_params, thermal, temp[i], 0.0)
            if not fluid_i:
                if not isothermal and not fluid_in_reach(cell_of[i], fluid_before, run_first, run_last, run_count):
                    eta[i] = 0.0  # out of every pair; kept out of the largest viscosity
                continue
        elif not fluid_i and not fluid_in_reach(cell_of[i], fluid_before, run_first, run_last, run_count):
            drho[i] = 0.0
            eta[i] = 0.0
            shear_rate[i] = 0.0
            vorticity[i] = 0.0
            stress[i, :] = 0.0
            stress_t[i, :] = 0.0
            continue
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ui = vel[i, 0]
        vi = vel[i, 1]
        wi = vel[i, 2]
        uvi = vvisc[i, 0]
        vvi = vvisc[i, 1]
        wvi = vvisc[i, 2]
        rhoi = rho[i]
        div = 0.0
        dif = 0.0
        gxx = 0.0
        gxy = 0.0
        gxz = 0.0
        gyx = 0.0
        gyy = 0.0
        gyz = 0.0
        gzx = 0.0
        gzy = 0.0
        gzz = 0.0
        count = 0
        near_fluid = fluid_i  # a wall row: whether any fluid particle lies within h
        c = cell_of[i]
        for k in range(run_count[c]):
            shx = run_shift[c, k, 0]
            shy = run_shift[c, k, 1]
            shz = run_shift[c, k, 2]
            for j in range(cell_start[run_first[c, k]], cell_start[run_last[c, k] + 1]):
                rx = xi - pos[j, 0] - shx
                ry = yi - pos[j, 1] - shy
                rz = zi - pos[j, 2] - shz
                r2 = rx * rx + ry * ry + rz * rz
                if r2 >= h2 or j == i:
                    continue
                f = grad_sigma * kernel_gradient_shape(kid, dim, math.sqrt(r2) * inv_h)
                vj = mass[j] / rho[j]
                if not near_fluid and kind[j] == FLUID:
                    near_fluid = True
                if fluid_i:
                    if count < capacity:
                        nbr[i, count] = j
                        nbr_f[i, count] = f
                    count += 1
                    div += vj * f * ((ui - vel[j, 0]) * rx + (vi - vel[j, 1]) * ry + (wi - vel[j, 2]) * rz)
                    if diffusion > 0.0:
                        # fluid neighbours only: wall densities are extrapolated, not transported
                        dif += (kind[j] == FLUID) * vj * (rhoi - rho[j]) * f
                if gradient:
                    du = vj * f * (vvisc[j, 0] - uvi)
                    dv = vj * f * (vvisc[j, 1] - vvi)
                    gxx += du * rx
                    gxy += du * ry
                    gyx += dv * rx
                    gyy += dv * ry
                    if dim == 3:
                        dw = vj * f * (vvisc[j, 2] - wvi)
                        gxz += du * rz
                        gyz += dv * rz
                        gzx += dw * rx
                        gzy += dw * ry
                        gzz += dw * rz
        if fluid_i:
            nbr_n[i] = count
            largest = max(largest, count)
            drho[i] = rhoi * div + diff_coef * dif
        else:
            drho[i] = 0.0
        if gradient:
            dxx = 2.0 * gxx
            dyy = 2.0 * gyy
            dzz = 2.0 * gzz
            dxy = gxy + gyx
            dxz = gxz + gzx
            dyz = gyz + gzy
            g = deformation_intensity(gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz)
            # a wall with no fluid within h is in no pair: 0 keeps it out of the largest viscosity
            e = viscosity_at(law, law_params, thermal, temp[i], g) if near_fluid else 0.0
            shear_rate[i] = g
            if dim == 3:
                vorticity[i] = math.sqrt((gzy - gyz) ** 2 + (gxz - gzx) ** 2 + (gyx - gxy) ** 2)
            else:
                vorticity[i] = gyx - gxy
            eta[i] = e
            stress[i, 0] = e * dxx
            stress[i, 1] = e * dyy
            stress[i, 2] = e * dzz
            stress[i, 3] = e * dxy
            stress[i, 4] = e * dxz
            stress[i, 5] = e * dyz
            stress_t[i, 0] = e * gxx
            stress_t[i, 1] = e * gyx
            stress_t[i, 2] = e * gzx
            stress_t[i, 3] = e * gxy
            stress_t[i, 4] = e * gyy
            stress_t[i, 5] = e * gzy
            stress_t[i, 6] = e * gxz
            stress_t[i, 7] = e * gyz
            stress_t[i, 8] = e * gzz
    return largest


@jit
def deformation_intensity(gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz):
    """``|D| = sqrt(tr(D D) / 2)`` with ``D = grad v + grad v^T`` (``g_ab = d v_a / d x_b``)."""
    dxx = 2.0 * gxx
    dyy = 2.0 * gyy
    dzz = 2.0 * gzz
    dxy = gxy + gyx
    dxz = gxz + gzx
    dyz = gyz + gzy
    return math.sqrt(0.5 * (dxx * dxx + dyy * dyy + dzz * dzz) + dxy * dxy + dxz * dxz + dyz * dyz)


@jit
def minimum_image(rx, ry, rz, px, py, pz, lx, ly, lz):
    """The separation wrapped to its nearest periodic image on the periodic axes (each at
    least 3 h long, so for neighbours the image is unique)."""
    if px:
        rx -= lx * math.floor(rx / lx + 0.5)
    if py:
        ry -= ly * math.floor(ry / ly + 0.5)
    if pz:
        rz -= lz * math.floor(rz / lz + 0.5)
    return rx, ry, rz


@pjit
def accelerations(ps, grid, nb, phys, viscous):
    """Pass B over the stored neighbour lists: ``dv/dt`` of fluid rows (walls get 0).

    Pressure, the viscous term (``scheme``: the divergence of ``stress``; the Morris term
    with ``eta``; or the Morris term plus the divergence of ``stress_t``), Monaghan
    artificial viscosity ``Pi_ij = -alpha c0 h_std mu_ij / rho_ij``
    for approaching pairs when ``alpha > 0``, and gravity. Distances are recomputed with
    the minimum image on periodic axes (each at least 3 h long, so it is unique).
    """
    pos = ps.pos
    vel = ps.vel
    vvisc = ps.vvisc
    rho = ps.rho
    p = ps.p
    mass = ps.mass
    kind = ps.kind
    stress = ps.stress
    stress_t = ps.stress_t
    eta = ps.eta
    acc = ps.acc
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    gravity = phys.gravity
    scheme = phys.scheme
    alpha = phys.alpha
    c0 = phys.c0
    h = phys.h
    n = pos.shape[0]
    hs = _H_STD * h
    eps2 = 0.01 * hs * hs
    av_coef = 2.0 * alpha * c0 * hs  # rho_ij = (rho_i + rho_j) / 2
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    for i in prange(n):
        if kind[i] != FLUID:
            acc[i, 0] = 0.0
            acc[i, 1] = 0.0
            acc[i, 2] = 0.0
            continue
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        ui = vel[i, 0]
        vi = vel[i, 1]
        wi = vel[i, 2]
        uvi = vvisc[i, 0]
        vvi = vvisc[i, 1]
        wvi = vvisc[i, 2]
        rhoi = rho[i]
        inv_rhoi = 1.0 / rhoi
        pi_r2 = p[i] * inv_rhoi * inv_rhoi
        etai = eta[i]
        sxx = stress[i, 0]
        syy = stress[i, 1]
        szz = stress[i, 2]
        sxy = stress[i, 3]
        sxz = stress[i, 4]
        syz = stress[i, 5]
        ax = 0.0
        ay = 0.0
        az = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            f = nbr_f[i, k]
            rx, ry, rz = minimum_image(xi - pos[j, 0], yi - pos[j, 1], zi - pos[j, 2], px, py, pz, lx, ly, lz)
            mj = mass[j]
            rhoj = rho[j]
            inv_rhoj = 1.0 / rhoj
            # pressure, symmetric form; F_ij r_ij = grad_i W_ij
            fr = -mj * (pi_r2 + p[j] * inv_rhoj * inv_rhoj) * f
            if alpha > 0.0:
                # approaching pairs only; min() rather than a branch the CPU cannot predict
                vr = min((ui - vel[j, 0]) * rx + (vi - vel[j, 1]) * ry + (wi - vel[j, 2]) * rz, 0.0)
                fr += av_coef * mj * vr * f / ((rx * rx + ry * ry + rz * rz + eps2) * (rhoi + rhoj))
            ax += fr * rx
            ay += fr * ry
            az += fr * rz
            if not viscous:
                continue
            if scheme != STRESS_TENSOR:
                # (r_ij . grad W) / r^2 is exactly F_ij: no 0.01 h^2 regulariser needed
                fv = -mj * inv_rhoj * inv_rhoi * (etai + eta[j]) * f
                ax += fv * (vvisc[j, 0] - uvi)
                ay += fv * (vvisc[j, 1] - vvi)
                az += fv * (vvisc[j, 2] - wvi)
                if scheme == MORRIS_FULL:
                    fs = mj * inv_rhoj * inv_rhoi * f
                    ax += fs * ((stress_t[i, 0] + stress_t[j, 0]) * rx + (stress_t[i, 1] + stress_t[j, 1]) * ry
                                + (stress_t[i, 2] + stress_t[j, 2]) * rz)
                    ay += fs * ((stress_t[i, 3] + stress_t[j, 3]) * rx + (stress_t[i, 4] + stress_t[j, 4]) * ry
                                + (stress_t[i, 5] + stress_t[j, 5]) * rz)
                    az += fs * ((stress_t[i, 6] + stress_t[j, 6]) * rx + (stress_t[i, 7] + stress_t[j, 7]) * ry
                                + (stress_t[i, 8] + stress_t[j, 8]) * rz)
            else:
                fs = mj * inv_rhoj * inv_rhoi * f
                txx = sxx + stress[j, 0]
                tyy = syy + stress[j, 1]
                tzz = szz + stress[j, 2]
                txy = sxy + stress[j, 3]
                txz = sxz + stress[j, 4]
                tyz = syz + stress[j, 5]
                ax += fs * (txx * rx + txy * ry + txz * rz)
                ay += fs * (txy * rx + tyy * ry + tyz * rz)
                az += fs * (txz * rx + tyz * ry + tzz * rz)
        acc[i, 0] = ax + gravity[0]
        acc[i, 1] = ay + gravity[1]
        acc[i, 2] = az + gravity[2]


@pjit
def heat_rates(ps, grid, nb, phys, dt):
    """``dT/dt`` of fluid rows over the stored neighbour lists (walls get 0); only called
    with a heat model, so an isothermal run does none of it. Conduction reads the
    ghost temperatures ``tghost`` (fixed-temperature walls).

    Conduction, Brookshaw (1985) / Cleary & Monaghan (1999, J. Comput. Phys. 148) with one
    conductivity ``k`` (their harmonic mean ``4 k_i k_j / (k_i + k_j)`` is then ``2 k``)::

        rho_i c_p dT_i/dt = 2 k sum_j V_j (T_i - T_j) F_ij        (F_ij = r_ij . grad W / r^2 < 0)

    over the fluid and the fixed-temperature walls; adiabatic walls are left out, so no
    heat crosses them (the kernel's missing part carries no flux). Exchange with the
    ambient at the free surface, ``q = h_a (T_a - T)`` per unit area: the surface per unit
    volume is taken from the colour gradient ``|grad c_i| = |sum_j V_j grad_i W_ij|``
    (Brackbill et al. 1992), which vanishes inside the fluid and next to walls (their
    particles count as material). Across a surface ``c`` falls from 1 to 0 and ``|grad c|``
    integrates to one, but the particles sample only the fluid side, where ``c`` falls to
    1/2 (the surface lies half a spacing out, where the kernel is symmetric): so the
    surface per volume is ``2 |grad c_i|`` (with ``|grad c|`` alone a square cooled at half
    the exact rate). With a step ``dt > 0`` the rate is limited so that the particle ends
    the step within the temperatures it mixes (0: the rate itself).
    """
    pos = ps.pos
    rho = ps.rho
    mass = ps.mass
    kind = ps.kind
    temp = ps.tghost
    fixed_temp = ps.fixed_temp
    dtemp = ps.dtemp
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    k_cond = phys.conductivity
    cp = phys.heat_capacity
    t_amb = phys.ambient_temperature
    h_amb = phys.ambient_exchange
    t_fixed = ps.temp  # fixed-temperature walls: their temperature
    px = periodic[0]
    py = periodic[1]
    pz = periodic[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    for i in prange(pos.shape[0]):
        if kind[i] != FLUID:
            dtemp[i] = 0.0
            continue
        ti = temp[i]
        lap = 0.0
        cgx = 0.0
        cgy = 0.0
        cgz = 0.0
        for k in range(nbr_n[i]):
            j = nbr[i, k]
            vf = mass[j] / rho[j] * nbr_f[i, k]
            if kind[j] == FLUID or fixed_temp[j] != 0:
                lap += vf * (ti - temp[j])
            if h_amb > 0.0:
                rx, ry, rz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                           px, py, pz, lx, ly, lz)
                cgx += vf * rx
                cgy += vf * ry
                cgz += vf * rz
        q = 2.0 * k_cond * lap
        if h_amb > 0.0:
            q += 2.0 * h_amb * math.sqrt(cgx * cgx + cgy * cgy + cgz * cgz) * (t_amb - ti)
        rate = q / (rho[i] * cp)
        if dt > 0.0:
            # local maximum principle: the step ends within the temperatures it mixes
            # (itself, its fluid neighbours, the fixed walls' own temperatures, the
            # ambient). A splashed particle beside a wall, with too few fluid particles
            # around the mirror point for a sound ghost fit, was taken to 40 K next to
            # 300 K ground; elsewhere the bound is not reached (a linear profile: each
            # particle lies between its neighbours)
            lo = ti
            hi = ti
            if h_amb > 0.0:
                lo = min(lo, t_amb)
                hi = max(hi, t_amb)
            for k in range(nbr_n[i]):
                j = nbr[i, k]
                if kind[j] == FLUID or fixed_temp[j] != 0:
                    tj = temp[j] if kind[j] == FLUID else t_fixed[j]
                    lo = min(lo, tj)
                    hi = max(hi, tj)
            rate = (min(max(ti + dt * rate, lo), hi) - ti) / dt
        dtemp[i] = rate


@pjit
def pressure_morris1997(rho, kind, rho0, c0, p):
    """Morris et al. (1997) equation of state ``p = c^2 (rho - rho0)`` for fluid rows."""
    c2 = c0 * c0
    for i in prange(rho.shape[0]):
        if kind[i] == FLUID:
            p[i] = c2 * (rho[i] - rho0)
