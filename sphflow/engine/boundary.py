"""No-slip walls of boundary particles.

Pressure: Adami, Hu & Adams (2012), J. Comput. Phys. 231, eq. (27): each wall particle
takes the fluid pressure around it with the hydrostatic correction, which is exact for
a fluid at rest::

    p_w = (sum_f p_f W_wf + (g - a_w) . sum_f rho_f r_wf W_wf) / sum_f W_wf
    rho_w = rho0 + p_w / c^2                    (Morris EOS inverted)

Velocity: the ghost velocity seen by the viscous terms continues the fluid's velocity
field into the wall while holding the wall velocity on the wall surface. Around the
particle's mirror point ``x_w + 2 s_w`` (``s_w``: offset to the nearest surface point
``x_s``) the fluid velocity is fitted by weighted least squares as
``v = v_wall + P(x - x_s)``, ``P`` a polynomial of degree 2 without constant term, and
the ghost velocity is ``v_wall + P(x_w - x_s)``. This is the mirror construction of
Marrone et al. (2011, Comput. Methods Appl. Mech. Engrg. 200) taken one order further,
so that a parabolic profile is continued with its curvature. Measured on plane
Poiseuille flow at 40 particles across (Morris viscous term, Wendland C2, h = 3 dx),
steady L2 error: Adami's ``2 v_wall - Shepard average at x_w`` 1.7 %, linear MLS at the
mirror point 1.7 %, this 0.26 % (what is left is the kernel's lattice moment error).
Where the fit is singular (too few fluid particles around the mirror point) the ghost
keeps the wall velocity.

(The fit's own gradient at ``x_w``, in place of the wall particle's kernel sum in pass A, was
removed: no validation case measured better with it; docs/numerics.md.)

Walls move rigidly with a constant prescribed velocity, so ``a_w = 0``. A wall particle
with no fluid in reach gets ``p = 0``, ``rho = rho0`` and its own velocity as ghost.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit, pjit, prange
from .kernels import kernel_shape
from .neighbours import BALANCE_BLOCK, balanced_row, balanced_span, cell_of_point, wrap
from .arrays import FLUID, WALL

# Relative pivot size below which the least-squares moment matrix counts as singular.
_SINGULAR = 1e-8


@jit
def mirror_body_force(gravity, px, py, pz):
    """The body force a wall's hydrostatic mirror holds: not along a periodic axis, where a
    periodic pressure has no mean gradient and the walls' friction carries it (a channel)."""
    return 0.0 if px else gravity[0], 0.0 if py else gravity[1], 0.0 if pz else gravity[2]


@jit
def fluid_in_reach(c, fluid_before, run_pattern, run_first, run_last, run_count):
    """Whether any fluid particle lies in the cells around cell ``c``.

    ``fluid_before[c]`` counts the fluid rows in cells before ``c`` (from the sort), so
    each run is checked in O(1); wall particles far from the fluid skip their work.
    """
    q = run_pattern[c]
    for k in range(run_count[q]):
        if fluid_before[c + run_last[q, k] + 1] > fluid_before[c + run_first[q, k]]:
            return True
    return False


@jit
def _solve_small(a, b, n):
    """Solve ``a[:n, :n] x = b[:n, :]`` in place by Gaussian elimination with partial
    pivoting; returns False when a pivot falls below ``_SINGULAR`` times the largest."""
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale = max(scale, abs(a[i, j]))
    if scale == 0.0:
        return False
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if abs(a[piv, col]) < _SINGULAR * scale:
            return False
        if piv != col:
            for j in range(n):
                a[col, j], a[piv, j] = a[piv, j], a[col, j]
            for j in range(b.shape[1]):
                b[col, j], b[piv, j] = b[piv, j], b[col, j]
        for r in range(col + 1, n):
            f = a[r, col] / a[col, col]
            for j in range(col, n):
                a[r, j] -= f * a[col, j]
            for j in range(b.shape[1]):
                b[r, j] -= f * b[col, j]
    for col in range(n - 1, -1, -1):
        for j in range(b.shape[1]):
            s = b[col, j]
            for k in range(col + 1, n):
                s -= a[col, k] * b[k, j]
            b[col, j] = s / a[col, col]
    return True


@pjit
def wall_pressure_adami2012(ps, grid, nb, phys):
    """Set ``p`` and ``rho`` of wall rows from the fluid around them (eq. 27).

    With the heat model, adiabatic walls (``fixed_temp == 0``) also take the Shepard
    average of the fluid temperature around them: it sets their viscosity (a
    temperature-dependent law), not a heat flux (they do not conduct).
    """
    pos = ps.pos
    rho = ps.rho
    p = ps.p
    kind = ps.kind
    temp = ps.temp
    fixed_temp = ps.fixed_temp
    cell_of = nb.cell_of
    cell_start = nb.cell_start
    fluid_before = nb.fluid_before
    run_pattern = grid.run_pattern
    run_first = grid.run_first
    run_last = grid.run_last
    run_shift = grid.run_shift
    run_count = grid.run_count
    h = phys.h
    kid = phys.kernel_id
    dim = phys.dim
    gravity = phys.gravity
    rho0 = phys.rho0
    c0 = phys.c0
    heat_on = phys.heat_on
    n = pos.shape[0]
    h2 = h * h
    inv_c2 = 1.0 / (c0 * c0)
    threads = nb.threads[0]
    span = balanced_span(n, threads)
    for t in prange(threads * span):  # the rows in the balanced order (sphflow.engine.neighbours)
        i = balanced_row(t, span, threads)
        if i >= n:
            continue
        if kind[i] != WALL:
            continue
        p[i] = 0.0
        rho[i] = rho0
        c = cell_of[i]
        if not fluid_in_reach(c, fluid_before, run_pattern, run_first, run_last, run_count):
            continue
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        sw = 0.0
        spw = 0.0
        srx = 0.0
        sry = 0.0
        srz = 0.0
        stw = 0.0
        q = run_pattern[c]
        for k in range(run_count[q]):
            shx = run_shift[q, k, 0]
            shy = run_shift[q, k, 1]
            shz = run_shift[q, k, 2]
            for j in range(cell_start[c + run_first[q, k]], cell_start[c + run_last[q, k] + 1]):
                if kind[j] != FLUID:
                    continue
                rx = xi - pos[j, 0] - shx
                ry = yi - pos[j, 1] - shy
                rz = zi - pos[j, 2] - shz
                r2 = rx * rx + ry * ry + rz * rz
                if r2 >= h2:
                    continue
                # the kernel's normalisation cancels in the ratio
                w = kernel_shape(kid, dim, math.sqrt(r2) / h)
                sw += w
                spw += p[j] * w
                if heat_on:
                    stw += temp[j] * w
                rw = rho[j] * w
                srx += rw * rx
                sry += rw * ry
                srz += rw * rz
        if sw > 0.0:
            pw = (spw + gravity[0] * srx + gravity[1] * sry + gravity[2] * srz) / sw
            p[i] = pw
            rho[i] = rho0 + pw * inv_c2
            if heat_on and fixed_temp[i] == 0:
                temp[i] = stw / sw


@pjit
def wall_ghost_velocity(ps, grid, nb, phys, v):
    """Set ``vvisc`` of wall rows to the ghost velocity continuing the fluid velocity ``v``
    (``ps.vel``; the velocity at the start of the step for the implicit viscous step);
    copy ``v`` into ``vvisc`` for fluid rows.

    With the heat model a linear fit of the same kind continues the fluid temperature into
    walls held at a fixed temperature, ``T_ghost = T_wall + G . (x_w - x_s)``, into ``tghost``: the
    Dirichlet condition then sits on the wall surface (wall particles simply at
    ``T_wall`` put it 0.6 dx inside the wall: the steady conduction slope between two
    walls was 2.8 % short at 40 particles across). Other rows copy ``temp``.
    """
    n = ps.pos.shape[0]
    # the rows in blocks, each a call of the serial _ghost_rows, which allocates its fit matrices
    # once per block (np.zeros inside the parallel loop allocated four arrays per wall row per step),
    # the blocks in the balanced order (sphflow.engine.neighbours.balanced_row)
    threads = nb.threads[0]
    span = balanced_span(n, threads)
    for b in prange(threads * (span // BALANCE_BLOCK)):
        first = balanced_row(b * BALANCE_BLOCK, span, threads)
        if first < n:
            _ghost_rows(first, min(n, first + BALANCE_BLOCK), ps, grid, nb, phys, v)


@jit
def _ghost_rows(first, last, ps, grid, nb, phys, v):
    """Rows ``first`` to ``last - 1`` of :func:`wall_ghost_velocity`."""
    pos = ps.pos
    vel = ps.vel
    rho = ps.rho
    mass = ps.mass
    kind = ps.kind
    to_surface = ps.to_surface
    vvisc = ps.vvisc
    temp = ps.temp
    fixed_temp = ps.fixed_temp
    tghost = ps.tghost
    ghost_fitted = ps.ghost_fitted
    cell_of = nb.cell_of
    cell_start = nb.cell_start
    fluid_before = nb.fluid_before
    run_pattern = grid.run_pattern
    run_first = grid.run_first
    run_last = grid.run_last
    run_shift = grid.run_shift
    run_count = grid.run_count
    lo = grid.lo
    inv_cell = grid.inv_cell
    ncell = grid.ncell
    periodic = grid.periodic
    length = grid.length
    h = phys.h
    kid = phys.kernel_id
    dim = phys.dim
    heat_on = phys.heat_on
    h2 = h * h
    amat = np.empty((9, 9))
    rhs = np.empty((9, 3))
    tmat = np.empty((3, 3))
    trhs = np.empty((3, 1))  # the temperature's linear fit: its own right-hand side
    basis = np.empty(9)
    for i in range(first, last):
        if kind[i] == FLUID:
            vvisc[i, 0] = v[i, 0]
            vvisc[i, 1] = v[i, 1]
            vvisc[i, 2] = v[i, 2]
        else:
            vvisc[i, 0] = vel[i, 0]
            vvisc[i, 1] = vel[i, 1]
            vvisc[i, 2] = vel[i, 2]
        if heat_on:
            tghost[i] = temp[i]
        ghost_fitted[i] = 0
        if kind[i] != WALL or not fluid_in_reach(cell_of[i], fluid_before, run_pattern, run_first, run_last, run_count):
            continue
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        sx = to_surface[i, 0]
        sy = to_surface[i, 1]
        sz = to_surface[i, 2]
        if sx == 0.0 and sy == 0.0 and sz == 0.0:
            continue
        mx = xi + 2.0 * sx
        my = yi + 2.0 * sy
        mz = zi + 2.0 * sz
        # the surface point x_s = x_w + s; where the mirror point wraps across a periodic
        # boundary, x_s moves with it (the fluid images are taken near the wrapped point)
        csx = xi + sx
        csy = yi + sy
        csz = zi + sz
        if periodic[0]:
            w = wrap(mx, lo[0], length[0])
            if abs(w - mx) > 0.5 * length[0]:
                csx += w - mx
            mx = w
        if periodic[1]:
            w = wrap(my, lo[1], length[1])
            if abs(w - my) > 0.5 * length[1]:
                csy += w - my
            my = w
        if periodic[2]:
            w = wrap(mz, lo[2], length[2])
            if abs(w - mz) > 0.5 * length[2]:
                csz += w - mz
            mz = w
        cm = cell_of_point(mx, my, mz, lo, inv_cell, ncell)
        if cm < 0:
            continue
        # fit v - v_wall = P(x - x_s) over the fluid around the mirror point, with P a
        # polynomial without constant term (so P = 0 at the surface point x_s: no slip),
        # then continue it into the wall: v_ghost = v_wall + P(x_w - x_s)
        for a in range(9):
            for b in range(9):
                amat[a, b] = 0.0
            for b in range(3):
                rhs[a, b] = 0.0
        for a in range(3):
            trhs[a, 0] = 0.0
        thermal = heat_on and fixed_temp[i] != 0
        nbasis = dim + dim * (dim + 1) // 2
        q = run_pattern[cm]
        for k in range(run_count[q]):
            shx = run_shift[q, k, 0]
            shy = run_shift[q, k, 1]
            shz = run_shift[q, k, 2]
            for j in range(cell_start[cm + run_first[q, k]], cell_start[cm + run_last[q, k] + 1]):
                if kind[j] != FLUID:
                    continue
                xj = pos[j, 0] + shx
                yj = pos[j, 1] + shy
                zj = pos[j, 2] + shz
                r2 = (xj - mx) ** 2 + (yj - my) ** 2 + (zj - mz) ** 2
                if r2 >= h2:
                    continue
                w = mass[j] / rho[j] * kernel_shape(kid, dim, math.sqrt(r2) / h)
                # offsets in units of h keep the moment matrix well scaled
                _poly_basis((xj - csx) / h, (yj - csy) / h, (zj - csz) / h, dim, basis)
                du = v[j, 0] - vel[i, 0]
                dv = v[j, 1] - vel[i, 1]
                dw = v[j, 2] - vel[i, 2]
                for a in range(nbasis):
                    wa = w * basis[a]
                    for b in range(nbasis):
                        amat[a, b] += wa * basis[b]
                    rhs[a, 0] += wa * du
                    rhs[a, 1] += wa * dv
                    rhs[a, 2] += wa * dw
                if thermal:
                    d_temp = temp[j] - temp[i]
                    for a in range(dim):
                        trhs[a, 0] += w * basis[a] * d_temp
        if thermal:
            # temperature: the linear part of the fit only (the moments' leading block). The
            # quadratic continuation of a boundary layer thinner than h (hot fluid arriving
            # on a cold wall) overshoots and drove fluid below the wall temperature; the
            # linear one keeps the ghost on the far side of T_wall from the fluid.
            for a in range(dim):
                for b in range(dim):
                    tmat[a, b] = amat[a, b]
            if _solve_small(tmat, trhs, dim):
                tm = 0.0
                for a in range(dim):
                    tm += (-to_surface[i, a] / h) * trhs[a, 0]
                tghost[i] = temp[i] + tm
        if not _solve_small(amat, rhs, nbasis):
            continue
        _poly_basis(-sx / h, -sy / h, -sz / h, dim, basis)
        um = 0.0
        vm = 0.0
        wm = 0.0
        for a in range(nbasis):
            um += basis[a] * rhs[a, 0]
            vm += basis[a] * rhs[a, 1]
            wm += basis[a] * rhs[a, 2]
        vvisc[i, 0] = vel[i, 0] + um
        vvisc[i, 1] = vel[i, 1] + vm
        vvisc[i, 2] = vel[i, 2] + wm
        ghost_fitted[i] = 1


@jit
def _poly_basis(x, y, z, dim, out):
    """Monomials of degree 1 and 2 without the constant: x, y, (z), x^2, xy, y^2, (xz, yz, z^2)."""
    if dim == 2:
        out[0] = x
        out[1] = y
        out[2] = x * x
        out[3] = x * y
        out[4] = y * y
    else:
        out[0] = x
        out[1] = y
        out[2] = z
        out[3] = x * x
        out[4] = x * y
        out[5] = y * y
        out[6] = x * z
        out[7] = y * z
        out[8] = z * z
