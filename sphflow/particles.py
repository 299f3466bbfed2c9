"""The particles of a scenario, built from its blocks (the arrays: :class:`sphflow.engine.state.Particles`)."""

from __future__ import annotations

import numpy as np

from sphflow.derived import Derived
from sphflow.fields import FLUID, KIND_MEANINGS, WALL
from sphflow.spec import Box, Scenario
from sphflow.engine.state import Particles

__all__ = ["FLUID", "WALL", "KIND_MEANINGS", "Particles", "build_particles", "lattice"]


def lattice(box: Box, dx: float, dim: int) -> np.ndarray:
    """Cell-centred square lattice filling ``box``: ``lo + (k + 1/2) dx`` on each axis.

    The count per axis is ``round(extent / dx)`` so a box whose sides are whole multiples
    of ``dx`` is filled exactly; all blocks share the lattice when their corners do. A
    tilted box's lattice is tilted with it (:meth:`~sphflow.spec.Box.from_local`).
    """
    return box.from_local(_local_lattice(box, dx, dim), dim)


def _local_lattice(box: Box, dx: float, dim: int) -> np.ndarray:
    axes = []
    for a in range(dim):
        extent = box.hi[a] - box.lo[a]
        count = max(1, int(round(extent / dx)))
        axes.append(box.lo[a] + (np.arange(count) + 0.5) * dx)
    grid = np.meshgrid(*axes, indexing="ij")
    pts = np.zeros((grid[0].size, 3))
    for a in range(dim):
        pts[:, a] = grid[a].ravel()
    return pts


def _inside(pts: np.ndarray, box: Box, dim: int) -> np.ndarray:
    """Points (n, 3) strictly inside a (possibly tilted) box."""
    local = box.to_local(pts, dim) if box.tilt != 0.0 else pts
    m = np.ones(len(pts), bool)
    for a in range(dim):
        m &= (local[:, a] > box.lo[a]) & (local[:, a] < box.hi[a])
    return m


def _in_shape(pts: np.ndarray, block, dim: int) -> np.ndarray:
    """Sites (in the block's own frame) inside its shape: the box, its inscribed vertical
    cylinder or ellipsoid, or the surface mesh fitted into it."""
    if block.shape == "box" or (block.shape == "cylinder" and dim == 2):
        return np.ones(len(pts), bool)
    lo, hi = np.array(block.lo), np.array(block.hi)
    if block.shape == "mesh":
        return _in_mesh(pts, block.mesh, lo, hi)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    u = (pts[:, :dim] - centre) / half
    axes = dim - 1 if block.shape == "cylinder" else dim  # the cylinder ignores the vertical axis
    return np.einsum("ij,ij->i", u[:, :axes], u[:, :axes]) <= 1.0


def _in_mesh(pts: np.ndarray, path: str, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Sites inside a closed surface mesh scaled uniformly to fit ``[lo, hi]``, centred in
    plan and resting on the box's floor (the last axis is vertical)."""
    from sphflow.mesh import inside_mesh, load_mesh

    vertices, triangles = load_mesh(path)
    vmin, vmax = vertices.min(axis=0), vertices.max(axis=0)
    extent = np.maximum(vmax - vmin, 1e-300)
    scale = float(np.min((hi - lo) / extent))
    offset = lo + 0.5 * ((hi - lo) - extent * scale)
    offset[2] = lo[2]
    return inside_mesh(pts, (vertices - vmin) * scale + offset, triangles)


def _unique_sites(pts: np.ndarray, tilts: np.ndarray, dx: float, dim: int) -> np.ndarray:
    """Indices of the first particle on each lattice site (drops overlaps of blocks).

    Sites of blocks with one tilt are binned by cells of ``dx`` in that tilt's frame, so
    overlapping blocks merge even when their lattices are offset; a tilted lattice binned
    on the axis-aligned grid lost a third of its sites (two distinct sites share a cell).
    Blocks of different tilts do not share sites: the caller drops the later block's
    sites inside the earlier box.
    """
    keep = []
    for tilt in np.unique(tilts):
        rows = np.flatnonzero(tilts == tilt)
        local = Box(lo=[0.0] * dim, hi=[1.0] * dim, tilt=float(tilt)).to_local(pts[rows], dim)
        keys = np.floor(local / dx + 1e-6).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        keep.append(rows[first])
    return np.sort(np.concatenate(keep)) if keep else np.zeros(0, np.int64)


def build_particles(s: Scenario, d: Derived) -> Particles:
    """Fill the blocks with particles. Walls win: fluid inside a wall box is dropped.

    Fluid starts at rest or at its block's velocity, with density from the Morris EOS
    of the hydrostatic pressure when the block asks for it; walls carry their
    prescribed velocity.
    """
    dim, dx, rho0 = s.dim, s.dx, s.material.rho0
    c2 = d.sound_speed**2
    g = s.body_force()
    g_hydro = g.copy()
    g_hydro[: dim][np.array(s.periodic_axes(), bool)] = 0.0

    t_initial = s.heat.initial_temperature if s.heat is not None else 0.0

    fluid_pos, fluid_vel, fluid_rho, fluid_temp = [], [], [], []
    for k, block in enumerate(s.fluid):
        local = _local_lattice(block, dx, dim)
        keep = _in_shape(local, block, dim)
        local = local[keep]
        pts = block.from_local(local, dim)
        keep = np.ones(len(pts), bool)
        for wall in s.walls:
            keep &= ~_inside(pts, wall, dim)
        for other in s.fluid[:k]:
            if other.tilt != block.tilt:
                keep &= ~_inside(pts, other, dim)
        pts, local = pts[keep], local[keep]
        vel = np.zeros_like(pts)
        if block.velocity is not None:
            vel[:, :dim] = block.velocity
        rho = np.full(len(pts), rho0)
        if block.hydrostatic:
            if block.tilt == 0.0:
                # the depth below the block's "top" against the body force
                ref = np.array([block.hi[a] if g_hydro[a] < 0 else block.lo[a] for a in range(dim)] + [0.0] * (3 - dim))
                p = rho0 * np.maximum(0.0, (pts - ref) @ g_hydro)
            else:
                # a layer on a slope: the depth below its top face, under the normal component of g
                up = dim - 1
                g_normal = max(0.0, -(block.rotation(dim).T @ g_hydro)[up])
                p = rho0 * g_normal * np.maximum(0.0, block.hi[up] - local[:, up])
            rho = rho0 + p / c2
        fluid_pos.append(pts)
        fluid_vel.append(vel)
        fluid_rho.append(rho)
        fluid_temp.append(np.full(len(pts), block.temperature if block.temperature is not None else t_initial))
    fpos = np.concatenate(fluid_pos)
    if len(fpos) == 0:
        raise ValueError("the fluid blocks hold no particle (every site is inside a wall or outside the shape)")
    ftilt = np.concatenate([np.full(len(p), b.tilt) for p, b in zip(fluid_pos, s.fluid)])
    first = _unique_sites(fpos, ftilt, dx, dim)
    fpos = fpos[first]
    fvel, frho, ftemp = (np.concatenate(a)[first] for a in (fluid_vel, fluid_rho, fluid_temp))

    wall_pos, wall_vel, wall_temp = [np.zeros((0, 3))], [np.zeros((0, 3))], [np.zeros(0)]
    for k, wall in enumerate(s.walls):
        pts = lattice(wall, dx, dim)
        # an earlier wall wins where tilted walls overlap (aligned ones share sites, below)
        keep = np.ones(len(pts), bool)
        for other in s.walls[:k]:
            if other.tilt != wall.tilt:
                keep &= ~_inside(pts, other, dim)
        pts = pts[keep]
        vel = np.zeros_like(pts)
        if wall.velocity is not None:
            vel[:, :dim] = wall.velocity
        wall_pos.append(pts)
        wall_vel.append(vel)
        # NaN marks an adiabatic wall until the engine gives it its fluid's temperature
        wall_temp.append(np.full(len(pts), wall.temperature if wall.temperature is not None else np.nan))
    wpos = np.concatenate(wall_pos)
    wtilt = np.concatenate([np.zeros(0)] + [np.full(len(p), w.tilt) for p, w in zip(wall_pos[1:], s.walls)])
    first = _unique_sites(wpos, wtilt, dx, dim)
    wpos = wpos[first]
    wvel, wtemp = np.concatenate(wall_vel)[first], np.concatenate(wall_temp)[first]

    nf, nw = len(fpos), len(wpos)
    st = Particles.allocate(nf + nw)
    st.pos[:nf], st.pos[nf:] = fpos, wpos
    st.vel[:nf], st.vel[nf:] = fvel, wvel
    st.rho[:nf], st.rho[nf:] = frho, rho0
    st.mass[:] = d.particle_mass_fluid
    st.kind[nf:] = WALL
    st.to_surface[nf:] = wall_surface_offsets(wpos, s, d.h)
    st.vvisc[:] = st.vel
    st.temp[:nf] = ftemp
    st.fixed_temp[nf:] = np.isfinite(wtemp)
    st.temp[nf:] = np.where(np.isfinite(wtemp), wtemp, t_initial)
    return st


def wall_surface_offsets(wpos: np.ndarray, s: Scenario, h: float) -> np.ndarray:
    """For each wall particle, the offset to the nearest point of the wall surface.

    The surface is the boundary between wall boxes and the open part of the domain. On
    the lattice of the particle's own wall box (tilted with it), the nearest open site
    (inside the domain, in no wall box) within ``h + dx`` is found shell by shell; the
    surface point lies half a spacing before it on every lattice axis where they differ
    (exact for flat faces and corners of boxes on one lattice). Particles with no open
    site in reach get 0 (no surface).
    """
    dim, dx = s.dim, s.dx
    out = np.zeros((len(wpos), 3))
    if len(wpos) == 0:
        return out
    reach = int(np.ceil(h / dx)) + 1
    rng = np.arange(-reach, reach + 1)
    offsets = np.stack(np.meshgrid(*([rng] * dim), indexing="ij"), -1).reshape(-1, dim)
    offsets = offsets[np.any(offsets != 0, axis=1)]
    offsets = offsets[np.argsort(np.einsum("ij,ij->i", offsets, offsets), kind="stable")]
    lo, hi = np.array(s.domain.lo), np.array(s.domain.hi)
    periodic = np.array(s.periodic_axes(), bool)
    aligned = [w for w in s.walls if w.tilt == 0.0]
    tilted = [w for w in s.walls if w.tilt != 0.0]
    boxes_lo = np.array([w.lo for w in aligned]).reshape(-1, dim)
    boxes_hi = np.array([w.hi for w in aligned]).reshape(-1, dim)

    def in_any_wall(pts3: np.ndarray) -> np.ndarray:
        pts = pts3[:, None, :dim]
        m = np.any(np.all((pts > boxes_lo) & (pts < boxes_hi), axis=2), axis=1)
        for other in tilted:
            m |= _inside(pts3, other, dim)
        return m

    # the tilt of each particle's lattice: that of the first wall box holding it
    tilt = np.full(len(wpos), np.nan)
    for wall in s.walls:
        mine = np.isnan(tilt) & _inside(wpos, wall, dim)
        tilt[mine] = wall.tilt
    for wall in {w.tilt: w for w in s.walls}.values():
        todo = np.flatnonzero(tilt == wall.tilt)
        rot = wall.rotation(dim)[:dim, :dim]
        for off in offsets:
            if todo.size == 0:
                break
            pts3 = wpos[todo].copy()
            pts = pts3[:, :dim]  # a view: edits land in pts3
            pts += rot @ (off * dx)
            pts[:, periodic] = lo[periodic] + np.mod(pts[:, periodic] - lo[periodic], (hi - lo)[periodic])
            found = np.all((pts > lo) & (pts < hi), axis=1) & ~in_any_wall(pts3)
            out[todo[found], :dim] = rot @ (off * dx - np.sign(off) * 0.5 * dx)
            todo = todo[~found]
    return out
