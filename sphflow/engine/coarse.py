"""A coarse level for the implicit viscous step's conjugate gradients: the stiff rows' smooth modes.

Where a row's viscous diagonal outweighs its mass (a cold solid, a plug: ``h d_i`` up to 1e2-1e4,
``h = theta dt``), the Jacobi-scaled operator's smallest eigenvalues belong to modes that are
smooth over the stiff region, and Jacobi-PCG's iterations grow with its size in spacings (a 2D
J = 1e4 solid at ISPH's steps: 45 at 20 across, 79 at 40). The two-level additive preconditioner
(Nicolaides 1987; Toselli & Widlund 2005, ch. 3) adds an exact solve on piecewise-constant
velocities over aggregates::

    z = D^-1 r + Z E^-1 Z^T M r,      E = Z^T M B_morris Z

``Z`` the indicator of each aggregate (the stiff fluid rows, ``h (d_i + mirror_i) >`` :data:`STIFF_ROW`,
of a block of neighbour cells, :func:`coarse_space`), the same for every velocity component; ``E`` the
Galerkin product of the Morris part of ``M B`` (``M (I + h (D + mirror) - h C)``, symmetric and
positive definite; the nested term is left out of it, which the dense checks found costs one or two
iterations), so ``M P`` is symmetric positive definite and CG keeps its mass inner product. On dense
copies of mid-run operators (2D melting, J_solid = 1e4, ISPH's steps; PCG to 1e-6 of a random
right-hand side) it took 45 -> 18 iterations at 20 across and 79 -> 25 at 40 (docs/benchmarks/implicit_viscosity.md).
With implicit WCSPH the grad-div term is in ``E`` only by its mean diagonal, and a row counts as
stiff only where its viscous diagonal outweighs that too: on a J = 1e3 slump at c0 dt / h = 0.8-1.7,
where the acoustic term dominates, the coarse level with the Morris ``E`` took more iterations (108 ->
116, 185 -> 205), so the rule leaves it off there; on the 2D melting's cold solid it took 47 -> 17.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit
from .arrays import FLUID

STIFF_ROW = 3.0  # a row joins an aggregate where h (d_i + mirror_i) exceeds this (its mass one)
# the coarse level's size k: k^3 <= PAIRS_WEIGHT x the fluid rows' pairs keeps the inverse's 2 k^3 flops a solve
# (LAPACK, about ten times the pair loops' rate) near ten operator products (20 flops a pair); at most
# MAX_AGGREGATES (its k^2 floats); larger blocks of cells where more aggregates would
PAIRS_WEIGHT = 1000.0
MAX_AGGREGATES = 2000


@jit
def _aggregates(kind, cell_of, ncell, diag, mirror, h, shift, block, labels):
    """``labels``: each stiff fluid row's block of ``block`` neighbour cells per axis, numbered
    from 0 in row order (-1 off them); returns their count."""
    bx = (ncell[0] + block - 1) // block
    by = (ncell[1] + block - 1) // block
    bz = (ncell[2] + block - 1) // block
    slot = np.full(bx * by * bz, -1, np.int64)
    k = 0
    for i in range(kind.shape[0]):
        labels[i] = -1
        if kind[i] == FLUID and h * (diag[i] + mirror[i]) > STIFF_ROW * (1.0 + shift):
            c = cell_of[i]
            cx = c % ncell[0]
            cy = (c // ncell[0]) % ncell[1]
            cz = c // (ncell[0] * ncell[1])
            a = cx // block + bx * (cy // block + by * (cz // block))
            if slot[a] < 0:
                slot[a] = k
                k += 1
            labels[i] = slot[a]
    return k


@jit
def coarse_space(kind, mass, cell_of, ncell, nbr, nbr_n, pair_c, diag, mirror, h, shift, labels):
    """The aggregates (``labels``: the row's aggregate, -1 off them), the stiff rows of each block of
    ``b`` neighbour cells per axis, ``b`` the smallest (from 1) whose count ``k`` has
    ``k^3 <= PAIRS_WEIGHT pairs`` and ``k <= MAX_AGGREGATES`` (the 2D melting at 20 across: single
    cells, about 2 rows; the README's 3D one: 2 x 2 x 2 cells, about 22); and ``E^-1``, (k, k);
    k = 0 (no coarse level) where no row is stiff. ``shift``: implicit WCSPH's acoustic term by its
    mean diagonal, as in its Jacobi preconditioner (0 for the others): a row is stiff where its viscous
    diagonal outweighs the mass and that shift together, ``h (d_i + mirror_i) > STIFF_ROW (1 + shift)``,
    and ``E`` takes the shift on its diagonal."""
    pairs = 0
    for i in range(kind.shape[0]):
        if kind[i] == FLUID:
            pairs += nbr_n[i]
    largest = max(min((PAIRS_WEIGHT * pairs) ** (1.0 / 3.0), float(MAX_AGGREGATES)), 1.0)
    block = 1
    k = _aggregates(kind, cell_of, ncell, diag, mirror, h, shift, block, labels)
    while k > largest:
        block += 1
        k = _aggregates(kind, cell_of, ncell, diag, mirror, h, shift, block, labels)
    if k == 0:
        return np.zeros((0, 0))
    e = np.zeros((k, k))
    for i in range(kind.shape[0]):
        a = labels[i]
        if a < 0:
            continue
        m = mass[i]
        e[a, a] += m * (1.0 + shift + h * (diag[i] + mirror[i]))
        for n in range(nbr_n[i]):
            b = labels[nbr[i, n]]
            if b >= 0:
                e[a, b] -= m * h * pair_c[i, n]
    return np.ascontiguousarray(np.linalg.inv(e))


@jit
def coarse_correct(mass, labels, inverse, r, z):
    """``z += Z E^-1 Z^T M r``; returns ``(r, Z E^-1 Z^T M r)_M = g . E^-1 g`` with ``g = Z^T M r``
    (nothing, 0, without a coarse level)."""
    k = inverse.shape[0]
    if k == 0:
        return 0.0
    g = np.zeros((k, 3))
    for i in range(labels.shape[0]):
        a = labels[i]
        if a >= 0:
            for c in range(3):
                g[a, c] += mass[i] * r[i, c]
    y = inverse @ g
    for i in range(labels.shape[0]):
        a = labels[i]
        if a >= 0:
            for c in range(3):
                z[i, c] += y[a, c]
    return float(np.sum(g * y))
