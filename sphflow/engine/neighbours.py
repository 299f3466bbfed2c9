"""Cell-linked list (a sorted hash grid): O(N) neighbour search per step.

The domain is cut into cells at least ``h / 2`` wide, so every neighbour of a particle
lies within two cells of its own. Each step the particles are counting-sorted
by cell (x fastest), the state arrays are permuted into that order, and
``cell_start[c] : cell_start[c + 1]`` is the contiguous row range of cell ``c``. A
particle then visits its neighbour cells as a few contiguous runs (the five cells of a
row along x merge into one run), which keeps memory access streaming.

Periodic axes wrap the cell index; every run carries the shift (a multiple of the
domain length) that turns its particles into the nearest periodic image, so the pair
loops need no minimum-image branch. A periodic axis must be at least three kernel radii
long, or one particle could be seen twice.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit
from .state import Grid

CELLS_PER_H = 2


def make_grid(lo, hi, periodic, h: float, dim: int, cells_per_h: int = CELLS_PER_H) -> Grid:
    """Cells of size ``>= h / cells_per_h`` tiling ``[lo, hi]`` exactly (needed on periodic axes).

    With ``cells_per_h = 2`` a particle visits 5 x 5 (x 5) cells of half the radius:
    about 0.7 times the candidates of 3 x 3 (x 3) cells of the full radius.
    """
    lo3 = np.zeros(3)
    hi3 = np.ones(3)
    per3 = np.zeros(3, bool)
    lo3[:dim], hi3[:dim], per3[:dim] = lo, hi, periodic
    length = hi3 - lo3
    ncell = np.maximum(1, np.floor(length / h * cells_per_h * (1.0 + 1e-12)).astype(np.int64))
    ncell[dim:] = 1
    if np.any(per3 & (ncell < 2 * cells_per_h + 1)):
        raise ValueError("a periodic axis needs at least three kernel radii (three cells of size h)")
    inv_cell = ncell / length
    pattern, first, last, shift, count = _run_table(ncell, per3, length, cells_per_h)
    return Grid(lo3, length, ncell, inv_cell, per3, pattern, first, last, shift, count)


def _axis_classes(n: int, reach: int) -> tuple[np.ndarray, np.ndarray]:
    """Along one axis of ``n`` cells: the class of every cell (cells of one class see their
    neighbour cells at the same offsets, wrapped or cut the same way) and one cell of each class.

    The ``reach`` cells at either end are a class each, the interior one class; an axis of
    fewer than ``2 reach + 1`` cells has a class per cell.
    """
    if n < 2 * reach + 1:
        return np.arange(n, dtype=np.int64), np.arange(n, dtype=np.int64)
    cls = np.full(n, reach, np.int64)
    cls[:reach] = np.arange(reach)
    cls[n - reach:] = reach + 1 + np.arange(reach)
    rep = np.concatenate([np.arange(reach), [reach], n - reach + np.arange(reach)]).astype(np.int64)
    return cls, rep


def _run_table(ncell, periodic, length, reach):
    """The runs of cells within ``reach`` of every cell (merged along x) and their image shift,
    one table per pattern of cells (``pattern[c]``; first and last relative to the cell).

    A cell's runs depend only on where it lies along each axis (at an end, or inside), so
    3D has at most 125 patterns: the table of every cell (1000 bytes each in 3D, 2.1 KB per
    particle of a 1e6-particle dam break) becomes 8 bytes per cell.
    """
    (clx, repx), (cly, repy), (clz, repz) = (_axis_classes(int(v), reach) for v in ncell)
    pattern = (clx[None, None, :] + repx.size * (cly[None, :, None] + repy.size * clz[:, None, None])).ravel()
    first, last, shift, count = _pattern_runs(ncell, periodic, length, reach, repx, repy, repz)
    return pattern.astype(np.int64), first, last, shift, count


@jit
def _pattern_runs(ncell, periodic, length, reach, repx, repy, repz):
    """The runs of one cell of each pattern, relative to that cell."""
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    width = 2 * reach + 1
    # one x-merged run per row of cells in reach (width rows in 2D, width^2 in 3D), two
    # where a periodic x-axis splits a row: sized so, the table is 10x smaller in 2D
    # than a 3D-sized periodic one (it was 92 % of the memory of a 97k-particle dam break)
    max_runs = (2 if periodic[0] else 1) * width * (width if nz > 1 else 1)
    npat = repx.size * repy.size * repz.size
    first = np.zeros((npat, max_runs), np.int64)
    last = np.zeros((npat, max_runs), np.int64)
    shift = np.zeros((npat, max_runs, 3))
    count = np.zeros(npat, np.int64)
    for pz in range(repz.size):
        for py in range(repy.size):
            for px in range(repx.size):
                q = px + repx.size * (py + repy.size * pz)
                cx, cy, cz = repx[px], repy[py], repz[pz]
                c = cx + nx * (cy + ny * cz)
                k = 0
                for dz in range(-reach, reach + 1):
                    jz, sz = _wrap(cz + dz, nz, periodic[2], length[2], reach)
                    if jz < 0:
                        continue
                    for dy in range(-reach, reach + 1):
                        jy, sy = _wrap(cy + dy, ny, periodic[1], length[1], reach)
                        if jy < 0:
                            continue
                        open_run = False
                        for dxc in range(-reach, reach + 1):
                            jx, sx = _wrap(cx + dxc, nx, periodic[0], length[0], reach)
                            if jx < 0:
                                continue
                            cell = jx + nx * (jy + ny * jz) - c
                            if (
                                open_run
                                and cell == last[q, k - 1] + 1
                                and shift[q, k - 1, 0] == sx
                            ):
                                last[q, k - 1] = cell
                            else:
                                first[q, k] = cell
                                last[q, k] = cell
                                shift[q, k, 0] = sx
                                shift[q, k, 1] = sy
                                shift[q, k, 2] = sz
                                k += 1
                                open_run = True
                count[q] = k
    return first, last, shift, count


@jit
def _wrap(j, n, periodic, length, reach):
    """Cell index along one axis after wrapping, and the image shift; -1 if off the grid."""
    if j < 0:
        if periodic and n >= 2 * reach + 1:
            return j + n, -length
        return -1, 0.0
    if j >= n:
        if periodic and n >= 2 * reach + 1:
            return j - n, length
        return -1, 0.0
    return j, 0.0


@jit
def wrap(x, lo, length):
    """A coordinate wrapped into ``[lo, lo + length)`` (a periodic axis)."""
    return lo + (x - lo) % length


@jit
def cell_of_point(x, y, z, lo, inv_cell, ncell):
    """Cell index of a point, or -1 off the grid (also for NaN); a point on the upper
    face (within round-off) belongs to the last cell. Wrap periodic axes first."""
    fx = (x - lo[0]) * inv_cell[0]
    fy = (y - lo[1]) * inv_cell[1]
    fz = (z - lo[2]) * inv_cell[2]
    # written so that NaN fails the comparisons
    if not (fx >= 0.0 and fy >= 0.0 and fz >= 0.0):
        return -1
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    if not (fx <= nx * (1.0 + 1e-12) and fy <= ny * (1.0 + 1e-12) and fz <= nz * (1.0 + 1e-12)):
        return -1
    return min(int(fx), nx - 1) + nx * (min(int(fy), ny - 1) + ny * min(int(fz), nz - 1))


@jit
def bin_particles(pos, lo, inv_cell, ncell, cell_of):
    """Cell index of every particle; returns the first row outside the grid, or -1."""
    for i in range(pos.shape[0]):
        c = cell_of_point(pos[i, 0], pos[i, 1], pos[i, 2], lo, inv_cell, ncell)
        if c < 0:
            return i
        cell_of[i] = c
    return -1


@jit
def counting_sort(cell_of, ncells, cell_start, order):
    """Stable counting sort by cell: ``order`` lists rows cell by cell, ``cell_start`` has ncells + 1 entries."""
    cell_start[:] = 0
    for i in range(cell_of.size):
        cell_start[cell_of[i] + 1] += 1
    for c in range(ncells):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    for i in range(cell_of.size):
        c = cell_of[i]
        order[fill[c]] = i
        fill[c] += 1


@jit
def neighbour_pairs(pos, h, cell_of, cell_start, run_pattern, run_first, run_last, run_shift, run_count):
    """All pairs ``(i, j)``, ``i != j``, closer than ``h``, as two arrays (rows of sorted state).

    Used by tests (against brute force) and analysis; the engine's pair loops walk the
    same runs inline.
    """
    h2 = h * h
    n = pos.shape[0]
    cnt = 0
    for sweep in range(2):
        if sweep == 1:
            out_i = np.empty(cnt, np.int64)
            out_j = np.empty(cnt, np.int64)
            cnt = 0
        for i in range(n):
            c = cell_of[i]
            q = run_pattern[c]
            for k in range(run_count[q]):
                sx = run_shift[q, k, 0]
                sy = run_shift[q, k, 1]
                sz = run_shift[q, k, 2]
                for j in range(cell_start[c + run_first[q, k]], cell_start[c + run_last[q, k] + 1]):
                    rx = pos[i, 0] - pos[j, 0] - sx
                    ry = pos[i, 1] - pos[j, 1] - sy
                    rz = pos[i, 2] - pos[j, 2] - sz
                    if j != i and rx * rx + ry * ry + rz * rz < h2:
                        if sweep == 1:
                            out_i[cnt] = i
                            out_j[cnt] = j
                        cnt += 1
    return out_i, out_j


def find_pairs(pos: np.ndarray, grid: Grid, h: float) -> set[tuple[int, int]]:
    """Neighbour pairs of unsorted positions, as original row indices (a test helper)."""
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    n = len(pos)
    cell_of = np.empty(n, np.int64)
    bad = bin_particles(pos, grid.lo, grid.inv_cell, grid.ncell, cell_of)
    if bad >= 0:
        raise ValueError(f"particle {bad} lies outside the grid")
    cell_start = np.empty(grid.ncells + 1, np.int64)
    order = np.empty(n, np.int64)
    counting_sort(cell_of, grid.ncells, cell_start, order)
    sorted_pos = pos[order]
    sorted_cell = cell_of[order]
    pi, pj = neighbour_pairs(
        sorted_pos, h, sorted_cell, cell_start, grid.run_pattern, grid.run_first, grid.run_last, grid.run_shift, grid.run_count
    )
    return set(zip(order[pi].tolist(), order[pj].tolist()))


def brute_force_pairs(pos: np.ndarray, h: float, lo, length, periodic) -> set[tuple[int, int]]:
    """O(N^2) reference with minimum-image distances."""
    pos = np.asarray(pos, dtype=np.float64)
    d = pos[:, None, :] - pos[None, :, :]
    for a in range(pos.shape[1]):
        if periodic[a]:
            d[..., a] -= length[a] * np.round(d[..., a] / length[a])
    r2 = np.einsum("ijk,ijk->ij", d, d)
    i, j = np.nonzero(r2 < h * h)
    return {(a, b) for a, b in zip(i.tolist(), j.tolist()) if a != b}


# Rows per block of the balanced parallel order (balanced_row).
BALANCE_BLOCK = 128


@jit
def balanced_span(n, threads):
    """Iterations per thread of a parallel loop over ``n`` rows in the balanced order: a whole
    number of blocks, ``threads * span >= n`` (the loop skips rows at or past ``n``)."""
    per = threads * BALANCE_BLOCK
    return ((n + per - 1) // per) * BALANCE_BLOCK


@jit
def balanced_row(t, span, threads):
    """The row of iteration ``t`` of ``prange(threads * span)``: the blocks of ``BALANCE_BLOCK``
    rows dealt round to the threads.

    Numba's parallel loops split their iterations into one contiguous range per thread, and
    the rows are sorted by cell: in a dam break one half of the rows (the floor, the column)
    held 72 % of the fluid, so the other thread waited. Iteration ``t`` of thread ``k = t // span``
    takes block ``m threads + k`` instead, so every thread gets rows from the whole domain, in
    blocks that keep the cell order's locality; one thread gives the rows in order. The rows
    are independent (each writes only its own), so the order changes no result.
    """
    k = t // span
    u = t - k * span
    m = u // BALANCE_BLOCK
    return (m * threads + k) * BALANCE_BLOCK + (u - m * BALANCE_BLOCK)
