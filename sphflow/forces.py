"""The two pair passes of a step: rates of density and deformation, then accelerations.

Notation: ``r_ij = x_i - x_j``, ``V_j = m_j / rho_j``, ``grad_i W_ij = F_ij r_ij`` with
``F_ij = sigma_d h^-(d+2) g(q)`` (see :mod:`sphflow.kernels`). Both passes are parallel
gathers: particle ``i`` sums over its own neighbours and writes only its own rows.

Pass A, :func:`density_rate_and_stress` (Paiva et al., after Monaghan 2005)::

    drho_i/dt  = rho_i sum_j V_j (v_i - v_j) . grad_i W_ij                  continuity
    (grad v)_i = sum_j V_j (v_j - v_i) (x) grad_i W_ij                      velocity gradient
    D_i = grad v + grad v^T,   |D_i| = sqrt(tr(D_i D_i) / 2),   S_i = eta(|D_i|) D_i

Pass B, :func:`accelerations`::

    dv_i/dt = g - sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2) grad_i W_ij           pressure
              + sum_j m_j / (rho_i rho_j) (S_i + S_j) . grad_i W_ij           stress divergence

or, with ``viscous_scheme = morris``, the Morris, Fox & Zhu (1997) eq. (8) laminar term
``sum_j m_j (eta_i + eta_j) (r_ij . grad_i W_ij) / (rho_i rho_j r_ij^2) v_ij``, which is
``sum_j m_j (eta_i + eta_j) F_ij v_ij / (rho_i rho_j)`` here: Morris's ``0.01 h^2``
regulariser guards a division that this form of the gradient does not have (it alone
cost 1.5 % of the effective viscosity at h = 3 dx).
Optional numerical terms: Monaghan (1992) artificial viscosity and Molteni & Colagrossi
(2009) density diffusion.
Wall particles enter with their Adami et al. (2012) pressure, density and ghost velocity
(:mod:`sphflow.boundary`); continuity sees their prescribed velocity (no penetration),
the viscous terms their ghost velocity (no slip).
"""

from __future__ import annotations

import math

import numpy as np

from sphflow._jit import pjit, prange
from sphflow.kernels import kernel_gradient_shape
from sphflow.particles import FLUID
from sphflow.rheology import apparent_viscosity

# Smoothing lengths in the usual convention are half the support radius; the
# artificial viscosity and density diffusion formulas are written on it.
_H_STD = 0.5


@pjit
def density_rate_and_stress(
    pos, vel, vvisc, rho, mass, kind,
    cell_of, cell_start, run_first, run_last, run_shift, run_count,
    h, grad_sigma, kid, dim, law, law_params, diffusion, c0,
    with_gradient, drho, stress, eta, shear_rate,
):
    """Pass A: ``drho/dt`` for fluid rows; ``S = eta(|D|) D``, ``eta`` and ``|D|`` for all rows.

    ``with_gradient = False`` skips the velocity gradient (Newtonian Morris runs between
    frames), leaving ``eta`` at the law's zero-shear value and ``S = 0``.
    ``diffusion`` is the delta-SPH coefficient ``delta``; 0 switches it off.
    """
    n = pos.shape[0]
    h2 = h * h
    diff_coef = 2.0 * diffusion * _H_STD * h * c0
    for i in prange(n):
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
        fluid_i = kind[i] == FLUID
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
        c = cell_of[i]
        for k in range(run_count[c]):
            sx = run_shift[c, k, 0]
            sy = run_shift[c, k, 1]
            sz = run_shift[c, k, 2]
            for j in range(cell_start[run_first[c, k]], cell_start[run_last[c, k] + 1]):
                rx = xi - pos[j, 0] - sx
                ry = yi - pos[j, 1] - sy
                rz = zi - pos[j, 2] - sz
                r2 = rx * rx + ry * ry + rz * rz
                if r2 >= h2 or j == i:
                    continue
                f = grad_sigma * kernel_gradient_shape(kid, dim, math.sqrt(r2) / h)
                vj = mass[j] / rho[j]
                wx = f * rx
                wy = f * ry
                wz = f * rz
                if fluid_i:
                    div += vj * ((ui - vel[j, 0]) * wx + (vi - vel[j, 1]) * wy + (wi - vel[j, 2]) * wz)
                    if diffusion > 0.0 and kind[j] == FLUID:
                        dif += vj * (rhoi - rho[j]) * f
                if with_gradient:
                    du = vj * (vvisc[j, 0] - uvi)
                    dv = vj * (vvisc[j, 1] - vvi)
                    dw = vj * (vvisc[j, 2] - wvi)
                    gxx += du * wx
                    gxy += du * wy
                    gyx += dv * wx
                    gyy += dv * wy
                    if dim == 3:
                        gxz += du * wz
                        gyz += dv * wz
                        gzx += dw * wx
                        gzy += dw * wy
                        gzz += dw * wz
        drho[i] = rhoi * div + diff_coef * dif if fluid_i else 0.0
        dxx = 2.0 * gxx
        dyy = 2.0 * gyy
        dzz = 2.0 * gzz
        dxy = gxy + gyx
        dxz = gxz + gzx
        dyz = gyz + gzy
        g = math.sqrt(0.5 * (dxx * dxx + dyy * dyy + dzz * dzz) + dxy * dxy + dxz * dxz + dyz * dyz)
        e = apparent_viscosity(law, law_params, g)
        shear_rate[i] = g
        eta[i] = e
        stress[i, 0] = e * dxx
        stress[i, 1] = e * dyy
        stress[i, 2] = e * dzz
        stress[i, 3] = e * dxy
        stress[i, 4] = e * dxz
        stress[i, 5] = e * dyz


@pjit
def accelerations(
    pos, vel, vvisc, rho, p, mass, kind, stress, eta,
    cell_of, cell_start, run_first, run_last, run_shift, run_count,
    h, grad_sigma, kid, dim, gravity, morris, alpha, c0, acc,
):
    """Pass B: ``dv/dt`` of fluid rows (walls get 0): pressure, viscous stress, body force.

    ``morris`` selects the Morris (1997) laminar viscous term instead of the stress
    divergence; ``alpha > 0`` adds Monaghan's artificial viscosity
    ``Pi_ij = -alpha c0 h mu_ij / rho_ij`` for approaching pairs.
    """
    n = pos.shape[0]
    h2 = h * h
    hs = _H_STD * h
    eps2 = 0.01 * hs * hs
    for i in prange(n):
        if kind[i] != FLUID:
            acc[i, 0] = 0.0
            acc[i, 1] = 0.0
            acc[i, 2] = 0.0
            continue
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        rhoi = rho[i]
        pi_r2 = p[i] / (rhoi * rhoi)
        sxx = stress[i, 0]
        syy = stress[i, 1]
        szz = stress[i, 2]
        sxy = stress[i, 3]
        sxz = stress[i, 4]
        syz = stress[i, 5]
        etai = eta[i]
        ax = 0.0
        ay = 0.0
        az = 0.0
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
                f = grad_sigma * kernel_gradient_shape(kid, dim, math.sqrt(r2) / h)
                mj = mass[j]
                rhoj = rho[j]
                wx = f * rx
                wy = f * ry
                wz = f * rz
                # pressure, symmetric form
                fp = -mj * (pi_r2 + p[j] / (rhoj * rhoj))
                ax += fp * wx
                ay += fp * wy
                az += fp * wz
                if morris:
                    # (r_ij . grad W) / r^2 is exactly F_ij: no 0.01 h^2 regulariser needed
                    fv = mj * (etai + eta[j]) * f / (rhoi * rhoj)
                    ax += fv * (vvisc[i, 0] - vvisc[j, 0])
                    ay += fv * (vvisc[i, 1] - vvisc[j, 1])
                    az += fv * (vvisc[i, 2] - vvisc[j, 2])
                else:
                    fs = mj / (rhoi * rhoj)
                    txx = sxx + stress[j, 0]
                    tyy = syy + stress[j, 1]
                    tzz = szz + stress[j, 2]
                    txy = sxy + stress[j, 3]
                    txz = sxz + stress[j, 4]
                    tyz = syz + stress[j, 5]
                    ax += fs * (txx * wx + txy * wy + txz * wz)
                    ay += fs * (txy * wx + tyy * wy + tyz * wz)
                    az += fs * (txz * wx + tyz * wy + tzz * wz)
                if alpha > 0.0:
                    vr = (
                        (vel[i, 0] - vel[j, 0]) * rx
                        + (vel[i, 1] - vel[j, 1]) * ry
                        + (vel[i, 2] - vel[j, 2]) * rz
                    )
                    if vr < 0.0:
                        mu = hs * vr / (r2 + eps2)
                        fa = mj * alpha * c0 * mu / (0.5 * (rhoi + rhoj))
                        ax += fa * wx
                        ay += fa * wy
                        az += fa * wz
        acc[i, 0] = ax + gravity[0]
        acc[i, 1] = ay + gravity[1]
        acc[i, 2] = az + gravity[2]


@pjit
def pressure_morris1997(rho, kind, rho0, c0, p):
    """Morris et al. (1997) equation of state ``p = c^2 (rho - rho0)`` for fluid rows."""
    c2 = c0 * c0
    for i in prange(rho.shape[0]):
        if kind[i] == FLUID:
            p[i] = c2 * (rho[i] - rho0)
