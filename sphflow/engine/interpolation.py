"""SPH interpolation of particle values onto arbitrary points (grids, lines), Shepard-normalised.

At a point ``x`` the kernel estimate of a field ``f`` carried by particles ``j`` of volume
``V_j = m_j / rho_j``, divided by the kernel estimate of 1 (Shepard 1968; in SPH e.g.
Randles & Libersky 1996, Monaghan 2005 sec. 3.4)::

    f(x) = sum_j f_j V_j W(|x - x_j|, h) / sum_j V_j W(|x - x_j|, h)

The division restores a constant field exactly where the kernel is cut off (the free
surface, a wall), and it cancels the kernel's normalisation, so only its shape
``f(q)`` of :mod:`sphflow.engine.kernels` is needed. A point with no particle within ``h``
gets NaN. The search bins the particles into cells of size ``h`` over their bounding
box, so each point visits its 3^d neighbour cells.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit
from .kernels import KERNELS, kernel_shape


def shepard(points: np.ndarray, positions: np.ndarray, values: np.ndarray, volumes: np.ndarray, h: float,
            kernel: str) -> np.ndarray:
    """Shepard-normalised SPH interpolation of ``values`` (n,) at ``points`` (p, d), particles at
    ``positions`` (n, d) with volumes ``volumes`` (n,), kernel ``kernel`` of support radius ``h``."""
    points = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    dim = positions.shape[1]
    if points.shape[1] != dim:
        raise ValueError(f"points: {points.shape[1]} coordinates each, the particles have {dim}")
    if kernel not in KERNELS:
        raise ValueError(f"kernel {kernel!r}: choose one of {', '.join(KERNELS)}")
    if not h > 0:
        raise ValueError(f"h: a positive support radius, got {h}")
    values = np.ascontiguousarray(values, dtype=np.float64)
    volumes = np.ascontiguousarray(volumes, dtype=np.float64)
    if not (values.shape == volumes.shape == positions.shape[:1]):
        raise ValueError(f"values, volumes: one per particle ({positions.shape[0]}), got {values.shape} and "
                         f"{volumes.shape}")
    keep = np.isfinite(values)  # a missing value is no sample (e.g. an unwritten field)
    positions, values, volumes = positions[keep], values[keep], volumes[keep]
    out = np.full(points.shape[0], np.nan)
    if positions.shape[0] == 0:
        return out
    lo = positions.min(axis=0)
    ncell = np.floor((positions.max(axis=0) - lo) / h).astype(np.int64) + 1
    cell = np.floor((positions - lo) / h).astype(np.int64)
    flat = np.ravel_multi_index(tuple(cell.T), tuple(ncell), order="F")
    order = np.argsort(flat, kind="stable")
    start = np.searchsorted(flat[order], np.arange(int(np.prod(ncell)) + 1))
    # pad to three axes (one cell along the missing ones) so one loop serves 1D, 2D and 3D
    lo3, ncell3 = np.zeros(3), np.ones(3, np.int64)
    lo3[:dim], ncell3[:dim] = lo, ncell
    _shepard(points, positions[order], values[order], volumes[order], start, lo3, ncell3, float(h),
             KERNELS[kernel].kid, dim, out)
    return out


@jit
def _shepard(points, pos, val, vol, start, lo, ncell, h, kid, dim, out):
    """Fill ``out`` at every point from the particles sorted by cell (``start``: first row per
    cell, x fastest, cells of size ``h`` from ``lo``; ``lo``, ``ncell`` padded to three axes)."""
    inv_h = 1.0 / h
    c = np.zeros(3, np.int64)
    for p in range(points.shape[0]):
        for a in range(dim):
            c[a] = int(np.floor((points[p, a] - lo[a]) * inv_h))
        num = 0.0
        den = 0.0
        for cz in range(max(c[2] - 1, 0), min(c[2] + 1, ncell[2] - 1) + 1):
            for cy in range(max(c[1] - 1, 0), min(c[1] + 1, ncell[1] - 1) + 1):
                for cx in range(max(c[0] - 1, 0), min(c[0] + 1, ncell[0] - 1) + 1):
                    flat = cx + ncell[0] * (cy + ncell[1] * cz)
                    for j in range(start[flat], start[flat + 1]):
                        r2 = 0.0
                        for a in range(dim):
                            d = points[p, a] - pos[j, a]
                            r2 += d * d
                        w = kernel_shape(kid, dim, np.sqrt(r2) * inv_h)
                        if w > 0.0:
                            num += val[j] * vol[j] * w
                            den += vol[j] * w
        if den > 0.0:
            out[p] = num / den
