"""Particle state (structure of arrays) and its construction from a scenario's blocks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sphflow.derived import Derived
from sphflow.spec import Box, Scenario

FLUID = 0
WALL = 1
KIND_MEANINGS = {FLUID: "fluid", WALL: "wall"}


@dataclass
class ParticleState:
    """Preallocated per-particle arrays. Vectors are (n, 3) with z = 0 in 2D.

    The engine keeps the arrays sorted by cell; ``pid`` maps each row back to the
    particle's id (its row in the trajectory file).
    """

    pos: np.ndarray  # (n, 3) position [m]
    vel: np.ndarray  # (n, 3) velocity [m/s]; walls: prescribed velocity
    rho: np.ndarray  # (n,) density [kg/m3]
    mass: np.ndarray  # (n,) mass [kg], [kg/m] in 2D
    kind: np.ndarray  # (n,) int32, FLUID or WALL
    pid: np.ndarray  # (n,) int64 particle id
    # work arrays, recomputed every step
    acc: np.ndarray  # (n, 3) dv/dt [m/s2]
    drho: np.ndarray  # (n,) drho/dt [kg/m3/s]
    p: np.ndarray  # (n,) pressure [Pa]
    to_surface: np.ndarray  # (n, 3) walls: offset to the nearest wall surface point [m] (0: none in reach)
    vvisc: np.ndarray  # (n, 3) velocity seen by viscous terms (walls: ghost velocity)
    stress: np.ndarray  # (n, 6) viscous stress S = eta D: xx, yy, zz, xy, xz, yz [Pa]
    stress_t: np.ndarray  # (n, 9) eta (grad v)^T, row-major [Pa] (the morris_full scheme)
    eta: np.ndarray  # (n,) apparent viscosity [Pa s]
    shear_rate: np.ndarray  # (n,) |D| [1/s]

    @property
    def n(self) -> int:
        return self.pos.shape[0]

    @classmethod
    def allocate(cls, n: int) -> "ParticleState":
        return cls(
            pos=np.zeros((n, 3)), vel=np.zeros((n, 3)), rho=np.zeros(n), mass=np.zeros(n),
            kind=np.zeros(n, np.int32), pid=np.arange(n, dtype=np.int64),
            to_surface=np.zeros((n, 3)),
            acc=np.zeros((n, 3)), drho=np.zeros(n), p=np.zeros(n), vvisc=np.zeros((n, 3)),
            stress=np.zeros((n, 6)), stress_t=np.zeros((n, 9)), eta=np.zeros(n), shear_rate=np.zeros(n),
        )

    def by_id(self, name: str) -> np.ndarray:
        """A copy of one array in particle-id order."""
        a = getattr(self, name)
        out = np.empty_like(a)
        out[self.pid] = a
        return out


def lattice(box: Box, dx: float, dim: int) -> np.ndarray:
    """Cell-centred square lattice filling ``box``: ``lo + (k + 1/2) dx`` on each axis.

    The count per axis is ``round(extent / dx)`` so a box whose sides are whole multiples
    of ``dx`` is filled exactly; all blocks share the lattice when their corners do.
    """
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
    m = np.ones(len(pts), bool)
    for a in range(dim):
        m &= (pts[:, a] > box.lo[a]) & (pts[:, a] < box.hi[a])
    return m


def _in_shape(pts: np.ndarray, block, dim: int) -> np.ndarray:
    """Sites inside the block's shape (the box, its inscribed vertical cylinder or ellipsoid)."""
    if block.shape == "box" or (block.shape == "cylinder" and dim == 2):
        return np.ones(len(pts), bool)
    lo, hi = np.array(block.lo), np.array(block.hi)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    u = (pts[:, :dim] - centre) / half
    axes = dim - 1 if block.shape == "cylinder" else dim  # the cylinder ignores the vertical axis
    return np.einsum("ij,ij->i", u[:, :axes], u[:, :axes]) <= 1.0


def _unique_sites(pts: np.ndarray, dx: float) -> np.ndarray:
    """Indices of the first particle on each lattice site (drops overlaps of blocks)."""
    keys = np.floor(pts / dx + 1e-6).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def build_particles(s: Scenario, d: Derived) -> ParticleState:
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

    fluid_pos, fluid_vel, fluid_rho = [], [], []
    for block in s.fluid:
        pts = lattice(block, dx, dim)
        keep = _in_shape(pts, block, dim)
        for wall in s.walls:
            keep &= ~_inside(pts, wall, dim)
        pts = pts[keep]
        vel = np.zeros_like(pts)
        if block.velocity is not None:
            vel[:, :dim] = block.velocity
        rho = np.full(len(pts), rho0)
        if block.hydrostatic:
            # reference corner: the block's "top" against the body force
            ref = np.array([block.hi[a] if g_hydro[a] < 0 else block.lo[a] for a in range(dim)] + [0.0] * (3 - dim))
            p = rho0 * np.maximum(0.0, (pts - ref) @ g_hydro)
            rho = rho0 + p / c2
        fluid_pos.append(pts)
        fluid_vel.append(vel)
        fluid_rho.append(rho)
    fpos = np.concatenate(fluid_pos)
    first = _unique_sites(fpos, dx)
    fpos, fvel, frho = fpos[first], np.concatenate(fluid_vel)[first], np.concatenate(fluid_rho)[first]

    wall_pos, wall_vel = [np.zeros((0, 3))], [np.zeros((0, 3))]
    for wall in s.walls:
        pts = lattice(wall, dx, dim)
        vel = np.zeros_like(pts)
        if wall.velocity is not None:
            vel[:, :dim] = wall.velocity
        wall_pos.append(pts)
        wall_vel.append(vel)
    wpos = np.concatenate(wall_pos)
    first = _unique_sites(wpos, dx) if len(wpos) else np.zeros(0, np.int64)
    wpos, wvel = wpos[first], np.concatenate(wall_vel)[first]

    nf, nw = len(fpos), len(wpos)
    st = ParticleState.allocate(nf + nw)
    st.pos[:nf], st.pos[nf:] = fpos, wpos
    st.vel[:nf], st.vel[nf:] = fvel, wvel
    st.rho[:nf], st.rho[nf:] = frho, rho0
    st.mass[:] = d.particle_mass_fluid
    st.kind[nf:] = WALL
    st.to_surface[nf:] = wall_surface_offsets(wpos, s, d.h)
    st.vvisc[:] = st.vel
    return st


def wall_surface_offsets(wpos: np.ndarray, s: Scenario, h: float) -> np.ndarray:
    """For each wall particle, the offset to the nearest point of the wall surface.

    The surface is the boundary between wall boxes and the open part of the domain. On
    the particles' own lattice, the nearest open site (inside the domain, in no wall box)
    within ``h + dx`` is found shell by shell; the surface point lies half a spacing
    before it on every axis where they differ (exact for flat faces and corners of
    lattice-aligned boxes). Particles with no open site in reach get 0 (no surface).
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
    boxes_lo = np.array([w.lo for w in s.walls])
    boxes_hi = np.array([w.hi for w in s.walls])
    todo = np.arange(len(wpos))
    for off in offsets:
        if todo.size == 0:
            break
        pts = wpos[todo, :dim] + off * dx
        pts[:, periodic] = lo[periodic] + np.mod(pts[:, periodic] - lo[periodic], (hi - lo)[periodic])
        in_domain = np.all((pts > lo) & (pts < hi), axis=1)
        in_wall = np.any(np.all((pts[:, None, :] > boxes_lo) & (pts[:, None, :] < boxes_hi), axis=2), axis=1)
        found = in_domain & ~in_wall
        step = off * dx - np.sign(off) * 0.5 * dx
        out[todo[found], :dim] = step
        todo = todo[~found]
    return out
