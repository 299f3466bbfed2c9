"""Fill a closed triangle surface mesh (STL, ascii or binary, or OBJ) with particles.

The particles sit on a cell-centred cubic lattice ``lo + (k + 1/2) dx`` spanning the
mesh's bounding box; a site is kept when it lies inside the surface. Only 3D is
supported: a surface mesh bounds a volume, and a 2D domain is a polygon, not a mesh.

Inside test (``inside_mesh``): ray parity. From each point a ray goes along +z and the
triangles it crosses strictly above the point are counted; an odd count means inside.
Work is grouped by triangle: the distinct (x, y) columns of the points are binned on an
xy grid, each triangle is tested only against the columns in the grid cells under its
xy bounding box, and each column's crossing heights are then counted per point by one
sort, so points sharing a column (a lattice) cost one ray.

Tie rule, so that a ray through an edge or a vertex is counted exactly once: each
point is displaced by an infinitesimal ``(eps, eps**2, eps**3)``, ``eps -> 0+``
(simulation of simplicity), and the exact ties are decided for the displaced point:

* in xy, a column exactly on a projected edge ``a -> b`` (``u = b - a``) is put on the
  side given by the sign of ``cross(u, p - a)``, or when that is zero of ``-u_y``, or
  when that is zero too of ``u_x``. Each edge's value is computed with its endpoints in
  one fixed (lexicographic x, y) order, so the triangles sharing an edge always agree,
  bit for bit, on which side the ray passes; a ray through a vertex thus enters exactly
  one triangle of each sheet. Triangles seen edge-on (vertical walls) are never crossed.
* in z, a crossing at exactly the point's height counts when the triangle's plane rises
  along the displacement (sign of dz/dx, else of dz/dy); on a level face it does not.
  So the rule is half-open: for the box ``[0, L]^3`` the inside is
  ``[0, L) x [0, L) x [0, L)``, and a point on any surface is classified consistently.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["fill_mesh", "inside_mesh", "load_mesh"]

_SUFFIXES = (".stl", ".obj")
_PAIRS_PER_CHUNK = 1 << 21  # (triangle, column) pairs tested at once: bounds memory


def load_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a closed surface mesh from an STL (ascii or binary) or OBJ file.

    Returns ``(vertices, triangles)``: vertices ``(V, 3)`` float64 and triangles
    ``(T, 3)`` int64 indices into them (duplicate vertices merged). Raises
    ``ValueError`` naming the file when the extension is not .stl/.obj, the file does
    not exist or cannot be parsed, it holds no triangles, or the surface is not closed
    (some edge is not shared by exactly two triangles).
    """
    import trimesh

    p = Path(path)
    if p.suffix.lower() not in _SUFFIXES:
        raise ValueError(f"mesh file {str(p)!r}: extension {p.suffix or '(none)'!r} not supported; "
                         f"allowed: {', '.join(_SUFFIXES)}")
    if not p.is_file():
        raise ValueError(f"mesh file {str(p)!r} does not exist")
    try:
        mesh = trimesh.load(str(p), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds on malformed input
        raise ValueError(f"mesh file {str(p)!r} cannot be parsed: {exc}") from exc
    faces = getattr(mesh, "faces", None)
    verts = getattr(mesh, "vertices", None)
    if faces is None or verts is None or len(faces) == 0:
        raise ValueError(f"mesh file {str(p)!r} holds no triangles")
    vertices = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    triangles = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not np.all(np.isfinite(vertices)):
        raise ValueError(f"mesh file {str(p)!r} has non-finite vertex coordinates")
    if not mesh.is_watertight:
        raise ValueError(f"mesh file {str(p)!r} is not a closed surface (not watertight): "
                         "every edge must be shared by exactly two triangles")
    return vertices, triangles


def _edge_data(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per triangle and edge k = (v_k, v_k+1): canonical start a, direction u, the
    orientation sign flip and the tie sign (see the module docstring)."""
    p0 = vertices[triangles]  # (T, 3, 3)
    p1 = np.roll(p0, -1, axis=1)  # edge k runs v_k -> v_{k+1}
    # canonical order: lexicographic on (x, y), so shared edges compute identical values
    swap = (p1[..., 0] < p0[..., 0]) | ((p1[..., 0] == p0[..., 0]) & (p1[..., 1] < p0[..., 1]))
    a = np.where(swap[..., None], p1, p0)[..., :2]
    b = np.where(swap[..., None], p0, p1)[..., :2]
    u = b - a
    flip = np.where(swap, -1.0, 1.0)
    tie = np.where(u[..., 1] != 0, -np.sign(u[..., 1]), np.sign(u[..., 0]))
    return a, u, flip, tie


def _column_crossings(cols: np.ndarray, vertices: np.ndarray, triangles: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every crossing of the vertical lines through ``cols`` (C, 2) with the triangles:
    returns (column index, z of the crossing, +1 where the triangle's plane rises along
    the displacement (eps, eps**2) else -1), one entry per crossing."""
    tri = vertices[triangles]
    tmin = tri[..., :2].min(axis=1)
    tmax = tri[..., :2].max(axis=1)
    lo, hi = tmin.min(axis=0), tmax.max(axis=0)
    # columns outside the mesh's xy box never cross it
    keep = np.nonzero(np.all((cols >= lo) & (cols <= hi), axis=1))[0]
    empty = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int8))
    if keep.size == 0:
        return empty
    span = hi - lo
    area = float(np.prod(np.maximum(span, 1e-300)))
    h = max(np.sqrt(area / keep.size), float(np.median((tmax - tmin).max(axis=1))))
    n = np.clip(np.floor(span / max(h, 1e-300)).astype(np.int64) + 1, 1, 4096)
    cell = np.where(span > 0, span / n, 1.0)

    def bin_of(xy: np.ndarray) -> np.ndarray:  # monotone in each coordinate
        return np.clip(np.floor((xy - lo) / cell).astype(np.int64), 0, n - 1)

    cb = bin_of(cols[keep])
    cid = cb[:, 0] * n[1] + cb[:, 1]
    order = np.argsort(cid, kind="stable")
    sorted_cols = keep[order]
    counts = np.bincount(cid, minlength=int(n[0] * n[1]))
    starts = np.concatenate(([0], np.cumsum(counts)))

    # expand triangles -> grid cells under their xy bounding box
    b0, b1 = bin_of(tmin), bin_of(tmax)
    ny_t = b1[:, 1] - b0[:, 1] + 1
    nc_t = (b1[:, 0] - b0[:, 0] + 1) * ny_t
    tc_tri = np.repeat(np.arange(len(triangles)), nc_t)
    k = np.arange(tc_tri.size) - np.repeat(np.cumsum(nc_t) - nc_t, nc_t)
    tc_cell = (b0[tc_tri, 0] + k // ny_t[tc_tri]) * n[1] + b0[tc_tri, 1] + k % ny_t[tc_tri]
    tc_n = counts[tc_cell]
    nz = tc_n > 0
    tc_tri, tc_cell, tc_n = tc_tri[nz], tc_cell[nz], tc_n[nz]
    if tc_tri.size == 0:
        return empty

    a, u, flip, tie = _edge_data(vertices, triangles)
    z = tri[..., 2]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    # dz/dx = -n_x / n_z, dz/dy = -n_y / n_z: the plane rises along (eps, eps**2)?
    rise = -np.sign(np.where(nrm[:, 0] != 0, nrm[:, 0], nrm[:, 1])) * np.sign(nrm[:, 2])
    rise = np.where(rise > 0, 1, -1).astype(np.int8)
    out_c, out_z, out_r = [], [], []
    cum = np.cumsum(tc_n)
    bounds = np.searchsorted(cum, np.arange(_PAIRS_PER_CHUNK, cum[-1], _PAIRS_PER_CHUNK), side="left") + 1
    for s, e in zip(np.concatenate(([0], bounds)), np.concatenate((bounds, [tc_tri.size]))):
        if e <= s:
            continue
        t_n = tc_n[s:e]
        pt = np.repeat(tc_tri[s:e], t_n)
        j = np.arange(pt.size) - np.repeat(np.cumsum(t_n) - t_n, t_n)
        pc = sorted_cols[np.repeat(starts[tc_cell[s:e]], t_n) + j]
        xy = cols[pc]
        inbox = np.all((xy >= tmin[pt]) & (xy <= tmax[pt]), axis=1)
        pt, pc, xy = pt[inbox], pc[inbox], xy[inbox]
        # signed edge functions, canonical per edge, times the orientation flip
        d = xy[:, None, :] - a[pt]
        uu = u[pt]
        o = uu[..., 0] * d[..., 1] - uu[..., 1] * d[..., 0]
        sgn = np.where(o != 0, np.sign(o), tie[pt]) * flip[pt]
        hit = (sgn[:, 0] != 0) & (sgn[:, 0] == sgn[:, 1]) & (sgn[:, 1] == sgn[:, 2])
        if not hit.any():
            continue
        w = (o * flip[pt])[hit]  # w_k is proportional to the weight of vertex k + 2
        zt = z[pt[hit]]
        den = w.sum(axis=1)
        num = w[:, 0] * zt[:, 2] + w[:, 1] * zt[:, 0] + w[:, 2] * zt[:, 1]
        zc = np.divide(num, den, out=zt.mean(axis=1), where=den != 0)
        out_c.append(pc[hit])
        out_z.append(zc)
        out_r.append(rise[pt[hit]])
    if not out_c:
        return empty
    return np.concatenate(out_c), np.concatenate(out_z), np.concatenate(out_r)


def inside_mesh(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Which of ``points`` (N, 3) lie inside the closed mesh (``vertices`` (V, 3),
    ``triangles`` (T, 3) indices): a boolean array (N,).

    Ray parity along +z with the tie rule of the module docstring: a ray through an
    edge or vertex is counted once, and a point exactly on the surface is classified as
    the point displaced by ``(eps, eps**2, eps**3)`` would be. The result is meaningful
    for a closed (watertight) surface; winding order does not matter.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    verts = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if pts.shape[0] == 0 or tris.shape[0] == 0:
        return np.zeros(pts.shape[0], dtype=bool)
    cols, col_of = np.unique(pts[:, :2], axis=0, return_inverse=True)
    col_of = col_of.reshape(-1)
    hc, hz, hr = _column_crossings(cols, verts, tris)
    # merge crossings and points, sorted by (column, z); at equal z a crossing goes after
    # the point when its plane rises along the displacement, else before: the crossings
    # after a point in its column are the ones above the displaced point
    n_h = hc.size
    key_c = np.concatenate((hc, col_of))
    key_z = np.concatenate((hz, pts[:, 2]))
    kind = np.concatenate((hr + 1, np.ones(pts.shape[0], np.int8)))  # 0 below, 1 point, 2 above
    order = np.lexsort((kind, key_z, key_c))
    is_hit = kind[order] != 1
    hits_upto = np.cumsum(is_hit)  # crossings at or before each sorted position
    per_col = np.bincount(hc, minlength=cols.shape[0])
    col_end = np.cumsum(per_col)  # crossings in columns <= c
    pos = np.empty_like(order)
    pos[order] = np.arange(order.size)
    p_pos = pos[n_h:]
    above = col_end[col_of] - hits_upto[p_pos]
    return (above % 2) == 1


def fill_mesh(path: str | Path, dx: float, *, origin: np.ndarray | None = None, scale: float = 1.0,
              dim: int = 3) -> np.ndarray:
    """Particle positions (N, 3) filling the closed surface mesh in ``path``.

    The vertices are multiplied by ``scale``, then translated so that the bounding
    box's minimum corner sits at ``origin`` (default: coordinates as in the file). The
    sites ``lo + (k + 1/2) dx`` of the cubic lattice spanning the bounding box
    ``[lo, hi]`` that lie inside the surface are returned (see ``inside_mesh`` for the
    rule on the surface itself). Only ``dim=3``: a surface mesh bounds a 3D volume.
    Raises ``ValueError`` for a bad file (see ``load_mesh``), a bad ``dx``/``scale``,
    or a mesh that holds no lattice site at this ``dx``.
    """
    if dim != 3:
        raise ValueError(f"dim={dim}: a surface mesh is 3D; fill_mesh supports dim=3 only")
    if not (np.isfinite(dx) and dx > 0):
        raise ValueError(f"dx must be a positive number, got {dx!r}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale!r}")
    vertices, triangles = load_mesh(path)
    vertices = vertices * float(scale)
    lo = vertices.min(axis=0)
    if origin is not None:
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise ValueError(f"origin must be a finite 3-vector, got {origin!r}")
        vertices = vertices - lo + o
        lo = vertices.min(axis=0)
    hi = vertices.max(axis=0)
    n = np.maximum(np.ceil((hi - lo) / dx).astype(np.int64), 1)
    axes = [lo[i] + (np.arange(n[i]) + 0.5) * dx for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    pos = grid[inside_mesh(grid, vertices, triangles)]
    if pos.shape[0] == 0:
        raise ValueError(f"mesh file {str(path)!r} holds no lattice site at dx={dx:g} "
                         f"(bounding box {hi - lo} after scale={scale:g}); use a smaller dx")
    return pos
