"""The pair loop of a step: density rate, deformation tensor and accelerations.

Notation: ``r_ij = x_i - x_j``, ``V_j = m_j / rho_j``, ``grad_i W_ij = F_ij r_ij`` with
``F_ij = sigma_d h^-(d+2) g(q)`` (see :mod:`sphflow.engine.kernels`). Both passes are parallel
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
Optional numerical terms: Monaghan (1992) artificial viscosity (on fluid-wall pairs with the
wall's own velocity: a friction on fluid sliding past; with its ghost velocity the dam break's
back-wall column was 14 % off Martin & Moyce against 7 %, and without it the run-up jet left the
tank) and Molteni & Colagrossi (2009) density diffusion. Optional
consistency terms: the kernel-gradient correction (Bonet & Lok 1999, ``B_i grad W`` in the
velocity gradient, the pair mean ``(B_i + B_j)/2`` in the Morris and stress pair terms,
``T_i B_i + T_j B_j`` in the nested one; see :func:`correction_tensor`). The Morris term's pair viscosity is a mean of the two
(:func:`pair_viscosity`, geometric by default) or the law at the pair's own shear rate
(:func:`pair_shear_rate_viscosity`, the yield-stress channels' default). With a heat model, :func:`heat_rates` walks the same lists for
``dT/dt`` (a separate pass, so isothermal runs carry no heat code in pass B).
Wall particles enter with their Adami et al. (2012) pressure and density and their ghost
velocity (:mod:`sphflow.engine.boundary`); continuity sees their prescribed velocity (no
penetration), the viscous terms their ghost velocity (no slip).
"""

from __future__ import annotations

import math

from ._jit import jit, pjit, prange
from .boundary import fluid_in_reach
from .kernels import kernel_gradient_shape
from .neighbours import balanced_row, balanced_span
from .arrays import FLUID
from .rheology import ISOTHERMAL, viscosity_at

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
    (records of :mod:`sphflow.engine.state`: particles, grid, neighbours, physics).

    The viscosity is the law at each particle's temperature ``temp`` when ``thermal``
    makes it temperature dependent (:func:`sphflow.engine.rheology.viscosity_at`).

    Fluid rows store their neighbours ``j`` and ``F_ij`` in ``nbr``/``nbr_f`` (``nbr_n``
    counts them, also beyond the capacity) for pass B. With ``gradient``, every row gets
    ``|D|``, ``eta(|D|)``, ``S = eta D``, ``T = eta (grad v)^T`` (row-major, for the
    ``morris_full`` scheme and the pair shear rate's mean, the only readers; unwritten otherwise) and the vorticity (walls from their ghost velocities, skipped with zeros where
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
    kcorr = ps.kernel_correction
    cell_of = nb.cell_of
    cell_start = nb.cell_start
    fluid_before = nb.fluid_before
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    run_pattern = grid.run_pattern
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
    corrected = phys.corrected
    quadratic = phys.quadratic and gradient  # 2D only (sphflow.spec)
    # T = eta (grad v)^T only where pass B reads it (72 bytes a particle left untouched otherwise)
    transposed = phys.scheme == MORRIS_FULL or phys.viscosity_mean == MEAN_PAIR_SHEAR_RATE
    n = pos.shape[0]
    h2 = h * h
    inv_h = 1.0 / h
    capacity = nbr.shape[1]
    diff_coef = 2.0 * diffusion * _H_STD * h * c0
    isothermal = thermal[0] == ISOTHERMAL
    eta_rest = viscosity_at(law, law_params, thermal, 0.0, 0.0) if isothermal else 0.0
    largest = 0
    threads = nb.threads[0]
    span = balanced_span(n, threads)
    for t in prange(threads * span):  # the rows in the balanced order (sphflow.engine.neighbours)
        i = balanced_row(t, span, threads)
        if i >= n:
            continue
        fluid_i = kind[i] == FLUID
        nbr_n[i] = 0
        if corrected and not fluid_i:
            set_identity(kcorr, i)  # fluid rows get theirs after the neighbour sum
        if not gradient:
            eta[i] = eta_rest if isothermal else viscosity_at(law, law_params, thermal, temp[i], 0.0)
            if not fluid_i:
                if not isothermal and not fluid_in_reach(cell_of[i], fluid_before, run_pattern, run_first, run_last, run_count):
                    eta[i] = 0.0  # out of every pair; kept out of the largest viscosity
                continue
        elif not fluid_i and not fluid_in_reach(cell_of[i], fluid_before, run_pattern, run_first, run_last, run_count):
            drho[i] = 0.0
            eta[i] = 0.0
            shear_rate[i] = 0.0
            vorticity[i] = 0.0
            for a in range(6):  # loops, not slice assignments: numba turns those into nested parfors
                stress[i, a] = 0.0
            if transposed:
                for a in range(9):
                    stress_t[i, a] = 0.0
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
        mxx = 0.0
        myy = 0.0
        mzz = 0.0
        mxy = 0.0
        mxz = 0.0
        myz = 0.0
        count = 0
        near_fluid = fluid_i  # a wall row: whether any fluid particle lies within h
        c = cell_of[i]
        q = run_pattern[c]
        for k in range(run_count[q]):
            shx = run_shift[q, k, 0]
            shy = run_shift[q, k, 1]
            shz = run_shift[q, k, 2]
            for j in range(cell_start[c + run_first[q, k]], cell_start[c + run_last[q, k] + 1]):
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
                if corrected and fluid_i:
                    vf = -vj * f  # the moment M = -sum_j V_j F_ij r_ij (x) r_ij (positive)
                    mxx += vf * rx * rx
                    myy += vf * ry * ry
                    mxy += vf * rx * ry
                    if dim == 3:
                        mzz += vf * rz * rz
                        mxz += vf * rx * rz
                        myz += vf * ry * rz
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
        if corrected and fluid_i:
            bxx, byy, bzz, bxy, bxz, byz = correction_tensor(mxx, myy, mzz, mxy, mxz, myz, dim)
            kcorr[i, 0] = bxx
            kcorr[i, 1] = byy
            kcorr[i, 2] = bzz
            kcorr[i, 3] = bxy
            kcorr[i, 4] = bxz
            kcorr[i, 5] = byz
            if gradient:
                gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz = corrected_gradient(
                    gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz, kcorr, i)
                if quadratic and count <= capacity:  # (else the caller grows the lists and repeats)
                    gxx, gxy, gyx, gyy = quadratic_row_gradient(i, gxx, gxy, gyx, gyy, pos, vvisc, mass, rho, nbr,
                                                                nbr_f, nbr_n, grid.periodic, grid.length, kcorr, h2)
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
            if transposed:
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


# The correction is relaxed to the plain kernel as the moment's smallest eigenvalue falls
# from _CORRECTED to _PLAIN (linearly in between): the top row of a free surface has 0.50
# (corrected in full), a splashed particle with a few neighbours ~0 (B = M^-1 would
# amplify its gradient without bound)
_CORRECTED = 0.4
_PLAIN = 0.2


@jit
def set_identity(kcorr, i):
    """Row ``i`` of the correction tensors to the identity (the plain kernel)."""
    kcorr[i, 0] = 1.0
    kcorr[i, 1] = 1.0
    kcorr[i, 2] = 1.0
    kcorr[i, 3] = 0.0
    kcorr[i, 4] = 0.0
    kcorr[i, 5] = 0.0


@jit
def correction_tensor(mxx, myy, mzz, mxy, mxz, myz, dim):
    """Bonet & Lok (1999) kernel-gradient correction ``B = M^-1`` of the moment
    ``M = -sum_j V_j F_ij r_ij (x) r_ij`` (the identity for a complete kernel sum; the
    Wendland C2 lattice at h = 3 dx gives 0.9974 I): with ``B grad W`` in place of
    ``grad W`` the gradient of a linear field is exact. Relaxed to the identity as the
    smallest eigenvalue ``lam`` of ``M`` falls from 0.4 to 0.2:
    ``B = w M^-1 + (1 - w) I``, ``w = (lam - 0.2) / 0.2`` clipped to [0, 1]. In 2D the
    ``zz`` entry is 1. Returns (xx, yy, zz, xy, xz, yz)."""
    if dim == 2:
        half_tr = 0.5 * (mxx + myy)
        lam = half_tr - math.sqrt(0.25 * (mxx - myy) ** 2 + mxy * mxy)
    else:
        lam = _smallest_eigenvalue(mxx, myy, mzz, mxy, mxz, myz)
    w = min(max((lam - _PLAIN) / (_CORRECTED - _PLAIN), 0.0), 1.0)
    if w == 0.0:
        return 1.0, 1.0, 1.0, 0.0, 0.0, 0.0
    if dim == 2:
        inv_det = 1.0 / (mxx * myy - mxy * mxy)
        ixx = myy * inv_det
        iyy = mxx * inv_det
        izz = 1.0
        ixy = -mxy * inv_det
        ixz = 0.0
        iyz = 0.0
    else:
        ixx, iyy, izz, ixy, ixz, iyz = _symmetric_inverse(mxx, myy, mzz, mxy, mxz, myz)
    v = 1.0 - w
    return w * ixx + v, w * iyy + v, w * izz + v, w * ixy, w * ixz, w * iyz


@jit
def symmetric_cofactors(axx, ayy, azz, axy, axz, ayz):
    """The cofactors of a symmetric 3x3 matrix, (xx, yy, zz, xy, xz, yz), and its determinant:
    ``A^-1 = C / det`` (the engine's one 3x3 inverse)."""
    cxx = ayy * azz - ayz * ayz
    cyy = axx * azz - axz * axz
    czz = axx * ayy - axy * axy
    cxy = axz * ayz - axy * azz
    cxz = axy * ayz - axz * ayy
    cyz = axy * axz - axx * ayz
    return cxx, cyy, czz, cxy, cxz, cyz, axx * cxx + axy * cxy + axz * cxz


@jit
def _symmetric_inverse(axx, ayy, azz, axy, axz, ayz):
    """The inverse of a symmetric 3x3 matrix, as (xx, yy, zz, xy, xz, yz)."""
    cxx, cyy, czz, cxy, cxz, cyz, det = symmetric_cofactors(axx, ayy, azz, axy, axz, ayz)
    inv_det = 1.0 / det
    return cxx * inv_det, cyy * inv_det, czz * inv_det, cxy * inv_det, cxz * inv_det, cyz * inv_det


@jit
def _smallest_eigenvalue(axx, ayy, azz, axy, axz, ayz):
    """The smallest eigenvalue of a symmetric 3x3 matrix (the trigonometric closed form,
    Smith 1961)."""
    p1 = axy * axy + axz * axz + ayz * ayz
    q = (axx + ayy + azz) / 3.0
    if p1 == 0.0:
        return min(axx, min(ayy, azz))
    bxx = axx - q
    byy = ayy - q
    bzz = azz - q
    p = math.sqrt((bxx * bxx + byy * byy + bzz * bzz + 2.0 * p1) / 6.0)
    det = bxx * (byy * bzz - ayz * ayz) - axy * (axy * bzz - ayz * axz) + axz * (axy * ayz - byy * axz)
    r = min(max(det / (2.0 * p * p * p), -1.0), 1.0)
    phi = math.acos(r) / 3.0
    return q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)


@jit
def corrected_gradient(gxx, gxy, gxz, gyx, gyy, gyz, gzx, gzy, gzz, kcorr, i):
    """``G B_i`` for a gradient summed with the plain kernel (``g_ab = d v_a / d x_b``;
    ``B`` symmetric, so replacing ``grad W`` by ``B grad W`` multiplies on the right)."""
    bxx = kcorr[i, 0]
    byy = kcorr[i, 1]
    bzz = kcorr[i, 2]
    bxy = kcorr[i, 3]
    bxz = kcorr[i, 4]
    byz = kcorr[i, 5]
    return (gxx * bxx + gxy * bxy + gxz * bxz, gxx * bxy + gxy * byy + gxz * byz, gxx * bxz + gxy * byz + gxz * bzz,
            gyx * bxx + gyy * bxy + gyz * bxz, gyx * bxy + gyy * byy + gyz * byz, gyx * bxz + gyy * byz + gyz * bzz,
            gzx * bxx + gzy * bxy + gzz * bxz, gzx * bxy + gzy * byy + gzz * byz, gzx * bxz + gzy * byz + gzz * bzz)


# The quadratic fit's curvature is relaxed to zero (the linear fit, B_i alone) as the smallest
# eigenvalue of its Schur complement over h^2 falls from 1e-3 to 5e-4. Measured on the
# sextic lattice at h = 3 dx: 0.036 inside, 0.025 in the second row of a free surface,
# 0.0029 in the top row, 1e-18 for a particle with 5 neighbours (the curvature undetermined).
_QUADRATIC = 1e-3
_LINEAR = 5e-4


@jit
def quadratic_row_gradient(i, gxx, gxy, gyx, gyy, pos, vel, mass, rho, nbr, nbr_f, nbr_n, periodic, length, kcorr,
                           h2):
    """:func:`quadratic_gradient` of the velocity ``vel`` at fluid row ``i``, its moments summed
    over the row's stored neighbours (pass A's lists; pass A and the implicit step's Picard
    update both call it), from the linear fit's ``(gxx, gxy, gyx, gyy)``."""
    mxx = 0.0
    myy = 0.0
    mxy = 0.0
    qxxx = 0.0
    qxxy = 0.0
    qxyy = 0.0
    qyyy = 0.0
    rxxxx = 0.0
    rxxxy = 0.0
    rxxyy = 0.0
    rxyyy = 0.0
    ryyyy = 0.0
    suxx = 0.0
    suxy = 0.0
    suyy = 0.0
    svxx = 0.0
    svxy = 0.0
    svyy = 0.0
    for k in range(nbr_n[i]):
        j = nbr[i, k]
        rx, ry, _ = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], periodic[0],
                                  periodic[1], periodic[2], length[0], length[1], length[2])
        w = -mass[j] / rho[j] * nbr_f[i, k]  # the moment's weight -V_j F_ij (positive)
        wxx = w * rx * rx
        wxy = w * rx * ry
        wyy = w * ry * ry
        mxx += wxx
        myy += wyy
        mxy += wxy
        qxxx += wxx * rx
        qxxy += wxy * rx
        qxyy += wxy * ry
        qyyy += wyy * ry
        rxxxx += wxx * rx * rx
        rxxxy += wxx * rx * ry
        rxxyy += wxx * ry * ry
        rxyyy += wxy * ry * ry
        ryyyy += wyy * ry * ry
        du = vel[j, 0] - vel[i, 0]
        dv = vel[j, 1] - vel[i, 1]
        suxx += wxx * du
        suxy += wxy * du
        suyy += wyy * du
        svxx += wxx * dv
        svxy += wxy * dv
        svyy += wyy * dv
    return quadratic_gradient(gxx, gxy, gyx, gyy, kcorr, i, mxx, myy, mxy, (qxxx, qxxy, qxyy, qyyy),
                              (rxxxx, rxxxy, rxxyy, rxyyy, ryyyy), (suxx, suxy, suyy), (svxx, svxy, svyy), h2)


@jit
def quadratic_gradient(gxx, gxy, gyx, gyy, kcorr, i, mxx, myy, mxy, q, r, su, sv, h2):
    """The 2D velocity gradient of a quadratic weighted least-squares fit (exact for
    quadratic fields), from the linear fit's ``G B_i`` (:func:`corrected_gradient`).

    Each component ``u`` is fitted over the neighbours as ``u_j - u_i = -g . r_ij +
    r_ij^T H r_ij / 2`` with the weights ``w_j = -V_j F_ij`` of the moment ``M``. The normal
    equations, in blocks ``[[M, A], [A^T, R]] [g; H] = [G; S]`` (``A`` from the third
    moments ``q_abc = sum_j w_j r_a r_b r_c``, ``R`` from the fourth ``r``, ``S`` from
    ``su = sum_j w_j (u_j - u_i) (r_x^2, r_x r_y, r_y^2)``), are solved through the Schur
    complement ``C = R - A^T M^-1 A``: ``H = C^-1 (S - A^T g1)``, ``g = g1 - M^-1 A H``,
    ``g1 = M^-1 G``. Where the support is whole and symmetric ``A = 0`` and ``g = g1``;
    under a free surface the linear fit reads the profile's curvature as slope (the
    shear of a traction-free layer, which vanishes at its top), and this fit does not.
    Used only where ``B_i = M^-1`` in full (the moment's smallest eigenvalue at least
    0.4); ``H`` relaxed to zero as ``C`` turns singular (``_QUADRATIC``, ``_LINEAR``).
    The vector arguments are tuples: ``q`` (xxx, xxy, xyy, yyy), ``r`` (xxxx, xxxy,
    xxyy, xyyy, yyyy), ``su`` and ``sv`` (xx, xy, yy). Returns (gxx, gxy, gyx, gyy)."""
    lam = 0.5 * (mxx + myy) - math.sqrt(0.25 * (mxx - myy) ** 2 + mxy * mxy)
    if lam < _CORRECTED:
        return gxx, gxy, gyx, gyy
    # A: the g-H block of the normal equations (H as Hxx, Hxy, Hyy); K = M^-1 A
    ax0 = -0.5 * q[0]
    ax1 = -q[1]
    ax2 = -0.5 * q[2]
    ay0 = -0.5 * q[1]
    ay1 = -q[2]
    ay2 = -0.5 * q[3]
    bxx = kcorr[i, 0]
    byy = kcorr[i, 1]
    bxy = kcorr[i, 3]
    kx0 = bxx * ax0 + bxy * ay0
    kx1 = bxx * ax1 + bxy * ay1
    kx2 = bxx * ax2 + bxy * ay2
    ky0 = bxy * ax0 + byy * ay0
    ky1 = bxy * ax1 + byy * ay1
    ky2 = bxy * ax2 + byy * ay2
    c00 = 0.25 * r[0] - (ax0 * kx0 + ay0 * ky0)
    c11 = r[2] - (ax1 * kx1 + ay1 * ky1)
    c22 = 0.25 * r[4] - (ax2 * kx2 + ay2 * ky2)
    c01 = 0.5 * r[1] - (ax0 * kx1 + ay0 * ky1)
    c02 = 0.25 * r[2] - (ax0 * kx2 + ay0 * ky2)
    c12 = 0.5 * r[3] - (ax1 * kx2 + ay1 * ky2)
    w = min(max((_smallest_eigenvalue(c00, c11, c22, c01, c02, c12) / h2 - _LINEAR) / (_QUADRATIC - _LINEAR),
                0.0), 1.0)
    if w == 0.0:
        return gxx, gxy, gyx, gyy
    ci = _symmetric_inverse(c00, c11, c22, c01, c02, c12)
    a = (ax0, ax1, ax2, ay0, ay1, ay2)
    k = (kx0, kx1, kx2, ky0, ky1, ky2)
    ux, uy = _curvature_corrected(gxx, gxy, su, a, k, ci, w)
    vx, vy = _curvature_corrected(gyx, gyy, sv, a, k, ci, w)
    return ux, uy, vx, vy


@jit
def _curvature_corrected(gx, gy, s, a, k, ci, w):
    """One velocity component of :func:`quadratic_gradient`: ``H = w C^-1 (S - A^T g1)``,
    then ``g = g1 - K H``; ``a`` and ``k`` the rows of ``A`` and ``K`` (x then y), ``ci`` the
    inverse of ``C`` as (00, 11, 22, 01, 02, 12)."""
    s0 = 0.5 * s[0] - (a[0] * gx + a[3] * gy)
    s1 = s[1] - (a[1] * gx + a[4] * gy)
    s2 = 0.5 * s[2] - (a[2] * gx + a[5] * gy)
    h0 = w * (ci[0] * s0 + ci[3] * s1 + ci[4] * s2)
    h1 = w * (ci[3] * s0 + ci[1] * s1 + ci[5] * s2)
    h2 = w * (ci[4] * s0 + ci[5] * s1 + ci[2] * s2)
    return gx - (k[0] * h0 + k[1] * h1 + k[2] * h2), gy - (k[3] * h0 + k[4] * h1 + k[5] * h2)


@jit
def correction_times(kcorr, i, rx, ry, rz):
    """``B_i r`` (the identity's rows give ``r``: walls, and fluid rows without the correction)."""
    return (kcorr[i, 0] * rx + kcorr[i, 3] * ry + kcorr[i, 4] * rz,
            kcorr[i, 3] * rx + kcorr[i, 1] * ry + kcorr[i, 5] * rz,
            kcorr[i, 4] * rx + kcorr[i, 5] * ry + kcorr[i, 2] * rz)


@jit
def pair_correction(kcorr, i, j, fluid_j, rx, ry, rz):
    """The corrected pair direction ``g = (B_i + B_j)/2 r_ij`` (so ``F_ij g`` replaces
    ``grad_i W_ij`` with a factor symmetric in ``i, j``: momentum stays conserved and the
    viscous operator symmetric; the stress_tensor scheme's divergence) and the Morris
    factor ``s = r . g / r^2`` (the Laplacian's second moment along the pair). The nested
    term takes ``T_i B_i + T_j B_j`` instead (:func:`correction_times`). For a wall neighbour (not ``fluid_j``)
    ``B_i`` alone: a wall particle's own kernel sum is cut off at the wall's outer edge,
    and walls stand in for the fluid's continuation."""
    w = 0.5 if fluid_j else 0.0  # the share of B_j
    bxx = kcorr[i, 0] + w * (kcorr[j, 0] - kcorr[i, 0])
    byy = kcorr[i, 1] + w * (kcorr[j, 1] - kcorr[i, 1])
    bzz = kcorr[i, 2] + w * (kcorr[j, 2] - kcorr[i, 2])
    bxy = kcorr[i, 3] + w * (kcorr[j, 3] - kcorr[i, 3])
    bxz = kcorr[i, 4] + w * (kcorr[j, 4] - kcorr[i, 4])
    byz = kcorr[i, 5] + w * (kcorr[j, 5] - kcorr[i, 5])
    gx = bxx * rx + bxy * ry + bxz * rz
    gy = bxy * rx + byy * ry + byz * rz
    gz = bxz * rx + byz * ry + bzz * rz
    s = (rx * gx + ry * gy + rz * gz) / (rx * rx + ry * ry + rz * rz)
    return gx, gy, gz, s


# the pair viscosity of the Morris term (numerics.viscosity_mean)
MEAN_ARITHMETIC = 0
MEAN_HARMONIC = 1
MEAN_GEOMETRIC = 2
MEAN_PAIR_SHEAR_RATE = 3  # the law at the pair's own shear rate (pass B only: pair_shear_rate_viscosity)
VISCOSITY_MEANS = {"arithmetic": MEAN_ARITHMETIC, "harmonic": MEAN_HARMONIC, "geometric": MEAN_GEOMETRIC,
                   "pair_shear_rate": MEAN_PAIR_SHEAR_RATE}

# pair_shear_rate: the bounds of the ratio |v_ij| / |G r_ij|, and the predicted difference
# (relative to |G| r) below which the ratio is 1
_RATIO_LO = 0.5
_RATIO_HI = 2.0
_PREDICTED_MIN = 0.1


@jit
def pair_viscosity(mean, eta_i, eta_j):
    """The pair viscosity of the Morris term as twice a mean of ``eta_i`` and ``eta_j``:
    the sum ``eta_i + eta_j`` (Morris et al. 1997), ``4 eta_i eta_j / (eta_i + eta_j)``
    (harmonic: two resistances in series, as Cleary & Monaghan 1999 take conductivities)
    or ``2 sqrt(eta_i eta_j)`` (geometric, between the two). All agree for a constant
    viscosity; across a steep change (a plug edge) the sum follows the stiff side and the
    harmonic mean the soft one (measured on channels: docs/benchmarks.md)."""
    if mean == MEAN_GEOMETRIC:
        return 2.0 * math.sqrt(eta_i * eta_j)
    if mean == MEAN_HARMONIC:
        e = eta_i + eta_j
        return 4.0 * eta_i * eta_j / e if e > 0.0 else 0.0
    return eta_i + eta_j


@jit
def pair_shear_rate_viscosity(law, law_params, thermal, temperature, stress_t, shear_rate, eta, i, j, rx, ry, rz,
                              dux, duy, duz):
    """Twice the law's viscosity at the pair's shear rate (``viscosity_mean = pair_shear_rate``).

    The particles' ``|D|`` is the kernel's average of the shear over its support, and a
    mean of their viscosities is a mean over two supports: where ``|D|`` is convex (a
    shear-thinning profile bending into a plug) both lie above the shear between the
    two. The pair's own shear rate rescales their mean ``|D|`` by how far the velocity
    difference ``du = v_j - v_i`` departs from the one their mean gradient
    ``G = (G_i + G_j) / 2`` predicts, ``-G r_ij``::

        g_ij = (|D|_i + |D|_j) / 2 * |du| / |G r_ij|

    In a channel (``u(y)``) this is the secant ``|u_j - u_i| / |y_j - y_i|`` whatever the
    smoothing. The ratio is bounded to [0.5, 2], and taken as 1 where ``|G r_ij|`` is under
    0.1 ``|G| r`` (a pair across the shear: its difference says nothing of the rate) or a
    viscosity is 0. ``G`` is read back from ``stress_t = eta G^T`` (row-major).
    """
    ei = eta[i]
    ej = eta[j]
    ratio = 1.0
    if ei > 0.0 and ej > 0.0:
        ai = 0.5 / ei
        aj = 0.5 / ej
        # G_ab = stress_t[3 b + a] / eta
        gxx = stress_t[i, 0] * ai + stress_t[j, 0] * aj
        gyx = stress_t[i, 1] * ai + stress_t[j, 1] * aj
        gzx = stress_t[i, 2] * ai + stress_t[j, 2] * aj
        gxy = stress_t[i, 3] * ai + stress_t[j, 3] * aj
        gyy = stress_t[i, 4] * ai + stress_t[j, 4] * aj
        gzy = stress_t[i, 5] * ai + stress_t[j, 5] * aj
        gxz = stress_t[i, 6] * ai + stress_t[j, 6] * aj
        gyz = stress_t[i, 7] * ai + stress_t[j, 7] * aj
        gzz = stress_t[i, 8] * ai + stress_t[j, 8] * aj
        px = gxx * rx + gxy * ry + gxz * rz
        py = gyx * rx + gyy * ry + gyz * rz
        pz = gzx * rx + gzy * ry + gzz * rz
        predicted = math.sqrt(px * px + py * py + pz * pz)
        g_norm = math.sqrt(gxx * gxx + gxy * gxy + gxz * gxz + gyx * gyx + gyy * gyy + gyz * gyz
                           + gzx * gzx + gzy * gzy + gzz * gzz)
        if predicted > _PREDICTED_MIN * g_norm * math.sqrt(rx * rx + ry * ry + rz * rz):
            actual = math.sqrt(dux * dux + duy * duy + duz * duz)
            ratio = min(max(actual / predicted, _RATIO_LO), _RATIO_HI)
    g = 0.5 * (shear_rate[i] + shear_rate[j]) * ratio
    return 2.0 * viscosity_at(law, law_params, thermal, temperature, g)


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
def nested_viscosity_share(ps, nb, phys):
    """``nested_share_i = min(eta_i, min_j eta_ij) / eta_i``: the nested term's viscosity as a
    share of ``eta_i``, capped by the Morris pair viscosities ``eta_ij`` of the particle's
    pairs (:func:`pair_viscosity`, twice a mean) on fluid rows; 1 on walls (boundary data,
    no lists of their own), without the cap, or for the pair shear rate's mean (explicit
    only). Only the morris_full scheme reads it; other schemes leave it unwritten.

    Why: in the mass inner product the viscous operator's quadratic form is
    ``sum_pairs V_i V_j eta_ij |F_ij| |v_i - v_j|^2 + sum_i V_i eta_i (|S_i|^2 - |W_i|^2)``
    (the Morris term, then the nested one with ``S``, ``W`` the symmetric and the skew part
    of the particle's velocity gradient): the nested term adds energy to rotation, which
    the Morris term must take out. In the continuum the two cancel (``div(2 eta D)``
    dissipates); with a mean below ``eta_i`` (geometric, harmonic) a stiff particle among
    soft ones has Morris pairs far weaker than its nested ``eta_i`` and the operator turns
    indefinite: the implicit step's conjugate gradients broke down and a J = 1e4 slump at
    H/dx 20 blew up. With the arithmetic mean ``eta_i + eta_j >= eta_i`` and nothing is
    capped."""
    if phys.scheme != MORRIS_FULL:
        return  # no nested term: nothing reads the share (pass B runs this every step)
    eta = ps.eta
    share = ps.nested_share
    nbr = nb.nbr
    nbr_n = nb.nbr_n
    mean = phys.viscosity_mean
    cap = mean != MEAN_PAIR_SHEAR_RATE
    kind = ps.kind
    for i in prange(eta.shape[0]):
        e = eta[i]
        s = 1.0
        if cap and kind[i] == FLUID and e > 0.0:
            low = e
            for k in range(nbr_n[i]):
                ej = eta[nbr[i, k]]
                if ej > 0.0:
                    low = min(low, pair_viscosity(mean, e, ej))
            s = low / e
        share[i] = s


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
    share = ps.nested_share
    eta = ps.eta
    acc = ps.acc
    kcorr = ps.kernel_correction
    nbr = nb.nbr
    nbr_f = nb.nbr_f
    nbr_n = nb.nbr_n
    length = grid.length
    periodic = grid.periodic
    pair_corrected = phys.pair_corrected
    mean = phys.viscosity_mean
    shear_rate = ps.shear_rate
    temp = ps.temp
    law = phys.law_id
    law_params = phys.law_params
    thermal = phys.thermal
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
    # the nested term's viscosity (also the implicit step's, which runs after this pass)
    nested_viscosity_share(ps, nb, phys)
    threads = nb.threads[0]
    span = balanced_span(n, threads)
    for t in prange(threads * span):  # the rows in the balanced order (sphflow.engine.neighbours)
        i = balanced_row(t, span, threads)
        if i >= n:
            continue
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
            # pressure, symmetric form; F_ij r_ij = grad_i W_ij (not corrected: the kernel
            # correction in this sum form blew the hydrostatic tank up at its free surface)
            fr = -mj * (pi_r2 + p[j] * inv_rhoj * inv_rhoj) * f
            if alpha > 0.0:
                # approaching pairs only; min() rather than a branch the CPU cannot predict
                # (a wall neighbour with its own velocity: module docstring)
                vr = min((ui - vel[j, 0]) * rx + (vi - vel[j, 1]) * ry + (wi - vel[j, 2]) * rz, 0.0)
                fr += av_coef * mj * vr * f / ((rx * rx + ry * ry + rz * rz + eps2) * (rhoi + rhoj))
            ax += fr * rx
            ay += fr * ry
            az += fr * rz
            if not viscous:
                continue
            if pair_corrected:
                gx, gy, gz, sc = pair_correction(kcorr, i, j, kind[j] == FLUID, rx, ry, rz)
            else:
                gx = rx
                gy = ry
                gz = rz
                sc = 1.0
            if scheme != STRESS_TENSOR:
                # (r_ij . grad W) / r^2 is exactly F_ij: no 0.01 h^2 regulariser needed
                dux = vvisc[j, 0] - uvi
                duy = vvisc[j, 1] - vvi
                duz = vvisc[j, 2] - wvi
                if mean == MEAN_PAIR_SHEAR_RATE:
                    pe = pair_shear_rate_viscosity(law, law_params, thermal, 0.5 * (temp[i] + temp[j]), stress_t,
                                                   shear_rate, eta, i, j, rx, ry, rz, dux, duy, duz)
                else:
                    pe = pair_viscosity(mean, etai, eta[j])
                fv = -mj * inv_rhoj * inv_rhoi * pe * f * sc
                ax += fv * dux
                ay += fv * duy
                az += fv * duz
                if scheme == MORRIS_FULL:
                    # the nested term with its capped viscosity (nested_viscosity_share), as
                    # s_i T_i B_i r_ij + s_j T_j B_j r_ij: minus the adjoint of the corrected
                    # gradient (the implicit operator symmetric; B = I without the correction)
                    fs = mj * inv_rhoj * inv_rhoi * f
                    si = share[i]
                    sj = share[j]
                    if pair_corrected:
                        gix, giy, giz = correction_times(kcorr, i, rx, ry, rz)
                        gjx, gjy, gjz = correction_times(kcorr, j, rx, ry, rz)
                    else:
                        gix = gjx = rx
                        giy = gjy = ry
                        giz = gjz = rz
                    ax += fs * (si * (stress_t[i, 0] * gix + stress_t[i, 1] * giy + stress_t[i, 2] * giz)
                                + sj * (stress_t[j, 0] * gjx + stress_t[j, 1] * gjy + stress_t[j, 2] * gjz))
                    ay += fs * (si * (stress_t[i, 3] * gix + stress_t[i, 4] * giy + stress_t[i, 5] * giz)
                                + sj * (stress_t[j, 3] * gjx + stress_t[j, 4] * gjy + stress_t[j, 5] * gjz))
                    az += fs * (si * (stress_t[i, 6] * gix + stress_t[i, 7] * giy + stress_t[i, 8] * giz)
                                + sj * (stress_t[j, 6] * gjx + stress_t[j, 7] * gjy + stress_t[j, 8] * gjz))
            else:
                fs = mj * inv_rhoj * inv_rhoi * f
                txx = sxx + stress[j, 0]
                tyy = syy + stress[j, 1]
                tzz = szz + stress[j, 2]
                txy = sxy + stress[j, 3]
                txz = sxz + stress[j, 4]
                tyz = syz + stress[j, 5]
                ax += fs * (txx * gx + txy * gy + txz * gz)
                ay += fs * (txy * gx + tyy * gy + tyz * gz)
                az += fs * (txz * gx + tyz * gy + tzz * gz)
        acc[i, 0] = ax + gravity[0]
        acc[i, 1] = ay + gravity[1]
        acc[i, 2] = az + gravity[2]


@pjit
def heat_rates(ps, grid, nb, heat, dt):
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
    k_cond = heat.conductivity
    cp = heat.heat_capacity
    t_amb = heat.ambient_temperature
    h_amb = heat.ambient_exchange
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
