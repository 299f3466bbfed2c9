"""The compiled passes against plain NumPy references written from their documented equations.

Each reference below is written from the docstrings of :mod:`sphflow.engine.forces` and
:mod:`sphflow.engine.boundary` (and the kernel formulas of :mod:`sphflow.engine.kernels`), not from the
compiled loops: brute-force O(N^2) pairs with the minimum image on periodic axes, the
kernels re-derived here (shape, ``f'(q)/q`` and normalisation, the latter two checked
numerically), the least-squares ghost fits solved with ``numpy.linalg``. Only the
viscosity laws are called from :mod:`sphflow.engine.rheology` (unit-tested on their own).

The state is a random cloud: a lattice with fluid particles displaced by up to 0.2 dx,
random velocities, densities and temperatures, walls on their lattice; set through
``Simulation.state`` and evaluated by ``Simulation.evaluate`` (the public interface),
compared in particle-id order. Every stage's reference takes the engine's *checked*
outputs of the stage before as input (e.g. pass B reads the engine's wall pressures,
ghost velocities and stresses, each compared in its own test), so a failure names the
stage that broke.

Tolerance: ``max |engine - reference| <= RTOL * max |reference|`` per array. The engine
sums in another order (cell order, and ``fastmath`` reassociation/contraction, see
:mod:`sphflow.engine._jit`), and sums of ~30-100 pair terms of mixed sign lose a digit or two to
cancellation; the ghost fits are solved from moment matrices (offsets in units of h)
compared strictly only below a condition number of 1e6, which turns 1e-16 round-off into
at most ~1e-10. Observed: 1e-16 to 2e-15 of the scale for the pair sums, up to 6e-12 for
the ghost velocities. 1e-9 leaves a margin of 100 over the worst and still catches any
wrong term, factor or neighbour (the breakages tried gave 6e-4 and up).

Walls "with no fluid in reach" are skipped by the engine (p = 0, their own velocity as
ghost, zero gradient); reach is the neighbourhood of cells of :mod:`sphflow.engine.neighbours`
(cells of at least h/2 tiling the domain, neighbours within two cells), reproduced here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sphflow.engine.forces import VISCOUS_SCHEMES
from sphflow.engine.rheology import viscosity as law_viscosity
from sphflow.runner import Simulation
from sphflow.spec import Scenario

RTOL = 1e-9
FLUID, WALL = 0, 1


# ---------------------------------------------------------------------------- kernels


def _shape(name: str, dim: int, q: np.ndarray) -> np.ndarray:
    """The kernel shape f(q) on q = r / h (support radius h), zero for q >= 1."""
    q = np.asarray(q, float)
    inside = q < 1.0
    if name == "wendland_c2":
        f = (1 - q) ** 4 * (1 + 4 * q)
    elif name == "cubic_spline":  # M4 on s = 2 q
        s = 2 * q
        f = np.where(s < 1, 1 - 1.5 * s**2 + 0.75 * s**3, 0.25 * np.clip(2 - s, 0, None) ** 3)
    elif name == "sextic":
        f = (1 - q**2) ** 3
    else:
        raise KeyError(name)
    return np.where(inside, f, 0.0)


def _dshape_over_q(name: str, dim: int, q: np.ndarray) -> np.ndarray:
    """g(q) = f'(q) / q, derived by hand from the shapes above."""
    q = np.asarray(q, float)
    inside = q < 1.0
    if name == "wendland_c2":
        # f' = -4 (1-q)^3 (1+4q) + 4 (1-q)^4 = -20 q (1-q)^3
        g = -20 * (1 - q) ** 3
    elif name == "cubic_spline":
        s = 2 * q
        # s < 1: df/dq = 2 (-3 s + 2.25 s^2) = q (-12 + 18 q); else df/dq = -1.5 (2 - s)^2
        qs = np.where(q > 0, q, 1.0)
        g = np.where(s < 1, -12 + 18 * q, -1.5 * np.clip(2 - s, 0, None) ** 2 / qs)
    elif name == "sextic":
        g = -6 * (1 - q**2) ** 2
    else:
        raise KeyError(name)
    return np.where(inside, g, 0.0)


# sigma_d for support radius 1 (every kernel vanishes at r = h in sphflow)
_SIGMA = {
    "wendland_c2": {2: 7 / math.pi, 3: 21 / (2 * math.pi)},
    "cubic_spline": {2: 40 / (7 * math.pi), 3: 8 / math.pi},
    "sextic": {2: 4 / math.pi, 3: 315 / (64 * math.pi)},
}


def _check_kernel(name: str, dim: int) -> None:
    """The reference kernel itself: unit integral, and g(q) q equal to f'(q) by differences."""
    q = (np.arange(200000) + 0.5) / 200000
    surface = 2 * math.pi * q if dim == 2 else 4 * math.pi * q**2
    integral = np.sum(_SIGMA[name][dim] * _shape(name, dim, q) * surface) / q.size
    assert abs(integral - 1) < 1e-8, (name, dim, integral)
    qq = np.linspace(0.05, 0.95, 19)
    eps = 1e-6
    fd = (_shape(name, dim, qq + eps) - _shape(name, dim, qq - eps)) / (2 * eps)
    assert np.allclose(_dshape_over_q(name, dim, qq) * qq, fd, rtol=1e-7, atol=1e-9), name


# ---------------------------------------------------------------------------- scenarios


def _box2d(rheology, scheme, kernel, heat, **numerics):
    """A closed 2D box (not periodic) of 3 wall layers, fluid to 0.8 of its height."""
    t = 0.3
    s = {
        "dim": 2, "dx": 0.1, "t_end": 1.0,
        "domain": {"lo": [-t, -t], "hi": [1 + t, 1 + t]},
        "fluid": [{"lo": [0, 0], "hi": [1, 0.8]}],
        "walls": [
            {"lo": [-t, -t], "hi": [1 + t, 0], **({"temperature": 350.0} if heat else {})},
            {"lo": [-t, 0], "hi": [0, 1 + t]},
            {"lo": [1, 0], "hi": [1 + t, 1 + t]},
            {"lo": [0, 1], "hi": [1, 1 + t], "velocity": [0.2, 0.0]},
        ],
        "gravity": [0.7, -9.81],
    }
    return _finish(s, rheology, scheme, kernel, heat, h_over_dx=3.0, **numerics)


def _channel2d(rheology, scheme, kernel, heat, **numerics):
    """A 2D channel periodic along x (16 columns), the upper wall moving."""
    t, length = 0.3, 1.6
    s = {
        "dim": 2, "dx": 0.1, "t_end": 1.0,
        "domain": {"lo": [0, -t], "hi": [length, 0.8 + t], "periodic": [True, False]},
        "fluid": [{"lo": [0, 0], "hi": [length, 0.8], "hydrostatic": False}],
        "walls": [
            {"lo": [0, -t], "hi": [length, 0], **({"temperature": 300.0} if heat else {})},
            {"lo": [0, 0.8], "hi": [length, 0.8 + t], "velocity": [0.5, 0.0]},
        ],
        "gravity": [2.0, -9.81],
    }
    return _finish(s, rheology, scheme, kernel, heat, h_over_dx=3.0, **numerics)


def _obstacle2d(rheology, scheme, kernel, heat, **numerics):
    """The 2D channel with a block on its floor against the periodic boundary x = 0: the
    mirror points of the block's walls at x = 0 lie across that boundary."""
    t, length = 0.3, 1.6
    s = {
        "dim": 2, "dx": 0.1, "t_end": 1.0,
        "domain": {"lo": [0, -t], "hi": [length, 0.8 + t], "periodic": [True, False]},
        "fluid": [{"lo": [0, 0], "hi": [length, 0.8], "hydrostatic": False}],
        "walls": [
            {"lo": [0, -t], "hi": [length, 0]},
            {"lo": [0, 0.8], "hi": [length, 0.8 + t], "velocity": [0.5, 0.0]},
            {"lo": [0, 0], "hi": [0.3, 0.4], **({"temperature": 330.0} if heat else {})},
        ],
        "gravity": [2.0, -9.81],
    }
    return _finish(s, rheology, scheme, kernel, heat, h_over_dx=3.0, **numerics)


def _channel3d(rheology, scheme, kernel, heat, **numerics):
    """A 3D channel periodic along x and z (7 x 7 columns, h = 2 dx), the upper wall moving."""
    t, length = 0.2, 0.7
    s = {
        "dim": 3, "dx": 0.1, "t_end": 1.0,
        "domain": {"lo": [0, -t, 0], "hi": [length, 0.5 + t, length], "periodic": [True, False, True]},
        "fluid": [{"lo": [0, 0, 0], "hi": [length, 0.5, length], "hydrostatic": False}],
        "walls": [
            {"lo": [0, -t, 0], "hi": [length, 0, length], **({"temperature": 360.0} if heat else {})},
            {"lo": [0, 0.5, 0], "hi": [length, 0.5 + t, length], "velocity": [0.3, 0.0, -0.2]},
        ],
        "gravity": [1.0, -9.81, 0.5],
    }
    return _finish(s, rheology, scheme, kernel, heat, h_over_dx=2.0, **numerics)


def _box3d(rheology, scheme, kernel, heat, **numerics):
    """A closed 3D box (not periodic, h = 2 dx), fluid to 0.8 of its height."""
    t = 0.2
    walls = [{"lo": [-t, -t, -t], "hi": [0.5 + t, 0.5 + t, 0], **({"temperature": 340.0} if heat else {})},
             {"lo": [-t, -t, 0.5], "hi": [0.5 + t, 0.5 + t, 0.5 + t], "velocity": [0.0, 0.3, 0.0]}]
    for a in range(2):
        lo, hi = [-t, -t, 0.0], [0.5 + t, 0.5 + t, 0.5]
        left_hi, right_lo = list(hi), list(lo)
        left_hi[a], right_lo[a] = 0.0, 0.5
        walls += [{"lo": lo, "hi": left_hi}, {"lo": right_lo, "hi": hi}]
    s = {
        "dim": 3, "dx": 0.1, "t_end": 1.0,
        "domain": {"lo": [-t] * 3, "hi": [0.5 + t] * 3},
        "fluid": [{"lo": [0, 0, 0], "hi": [0.5, 0.5, 0.4]}],
        "walls": walls,
        "gravity": [0.4, -0.6, -9.81],
    }
    return _finish(s, rheology, scheme, kernel, heat, h_over_dx=2.0, **numerics)


def _finish(s, rheology, scheme, kernel, heat, h_over_dx, **numerics):
    s["material"] = {"rho0": 1000.0, "rheology": rheology}
    s["numerics"] = {"kernel": kernel, "h_over_dx": h_over_dx, "viscous_scheme": scheme, "sound_speed": 12.0,
                     "artificial_viscosity": 0.3, "density_diffusion": 0.2, **numerics}
    if heat:
        s["heat"] = {"conductivity": 0.8, "heat_capacity": 1500.0, "initial_temperature": 320.0,
                     "ambient_temperature": 290.0, "ambient_exchange": 40.0}
    return Scenario.model_validate(s)


NEWTONIAN = {"model": "newtonian", "viscosity": 0.7}
YIELD = {"model": "mendes_dutra", "tau0": 2.0, "K": 0.8, "n": 0.5, "eta0": 3.0}

CASES = {
    # name: (builder, rheology, viscous_scheme asked, kernel, heat)
    "2d_box_newtonian_heat": (_box2d, NEWTONIAN, "morris_full", "wendland_c2", True),
    "2d_box_yield_morris_sextic": (_box2d, YIELD, "morris", "sextic", False),
    "2d_channel_yield_full_cubic": (_channel2d, YIELD, "morris_full", "cubic_spline", False),
    "2d_channel_block_at_x0_heat": (_obstacle2d, YIELD, "morris_full", "wendland_c2", True),
    "3d_channel_yield_stress_heat": (_channel3d, YIELD, "stress_tensor", "wendland_c2", True),
    "3d_box_yield_full": (_box3d, YIELD, "morris_full", "wendland_c2", False),
    "3d_box_newtonian_stress_cubic_heat": (_box3d, NEWTONIAN, "stress_tensor", "cubic_spline", True),
    # the kernel correction (its relaxation near the free surface and the walls exercised
    # by the displaced cloud) and the other pair viscosities
    "2d_box_yield_corrected_geometric": (_box2d, YIELD, "morris_full", "wendland_c2", False,
                                         {"kernel_correction": True, "viscosity_mean": "geometric"}),
    "3d_box_yield_corrected_harmonic": (_box3d, YIELD, "morris_full", "wendland_c2", False,
                                        {"kernel_correction": True, "viscosity_mean": "harmonic"}),
    "2d_channel_yield_corrected_stress": (_channel2d, YIELD, "stress_tensor", "sextic", False,
                                          {"kernel_correction": True}),
    # the correction in the velocity gradient only (kernel_correction = "gradient"; the pair terms plain)
    "2d_box_yield_gradient_corrected": (_box2d, YIELD, "morris_full", "wendland_c2", False,
                                        {"kernel_correction": "gradient"}),
    "3d_box_yield_gradient_corrected_stress": (_box3d, YIELD, "stress_tensor", "wendland_c2", False,
                                               {"kernel_correction": "gradient"}),
    # the velocity gradient of a quadratic fit (kernel_correction = "quadratic", 2D)
    "2d_box_yield_quadratic": (_box2d, YIELD, "morris_full", "wendland_c2", False,
                               {"kernel_correction": "quadratic"}),
    # the pair viscosity at the pair's shear rate (the yield-stress channels' defaults), 2D and 3D
    "2d_channel_yield_pair_rate": (_channel2d, YIELD, "morris_full", "wendland_c2", False,
                                   {"kernel_correction": True, "viscosity_mean": "pair_shear_rate"}),
    "3d_box_yield_pair_rate_morris": (_box3d, YIELD, "morris", "wendland_c2", False,
                                      {"viscosity_mean": "pair_shear_rate"}),
}


# ---------------------------------------------------------------------------- engine run


class Case:
    """One random state: the inputs, the engine's outputs, both in particle-id order."""

    def __init__(self, name: str):
        builder, rheology, scheme, kernel, heat, *numerics = CASES[name]
        self.name, self.kernel, self.heat_on = name, kernel, heat
        self.scenario = builder(rheology, scheme, kernel, heat, **(numerics[0] if numerics else {}))
        self.corrected = self.scenario.numerics.kernel_correction != "off"
        self.pair_corrected = self.scenario.numerics.kernel_correction == "full"
        self.viscosity_mean = self.scenario.numerics.viscosity_mean
        sim = self.sim = Simulation(self.scenario)
        st, sc, d = sim.state, self.scenario, sim.derived
        self.dim, self.h, self.c0, self.rho0 = sc.dim, d.h, d.sound_speed, sc.material.rho0
        self.rheology = sc.material.rheology.model
        self.law_params = np.array(d.law_parameters)
        self.gravity = np.asarray(sim.gravity, float)
        self.scheme = sim.scheme
        self.lo = np.zeros(3)
        self.length = np.ones(3)
        self.periodic = np.zeros(3, bool)
        self.lo[: self.dim] = sc.domain.lo
        self.length[: self.dim] = np.array(sc.domain.hi) - np.array(sc.domain.lo)
        self.periodic[: self.dim] = sc.periodic_axes()

        rng = np.random.default_rng(sum(map(ord, name)))
        n, dim, dx = st.n, self.dim, sc.dx
        fluid = st.kind == FLUID
        pos = st.pos.copy()
        pos[fluid, :dim] += rng.uniform(-0.2, 0.2, (fluid.sum(), dim)) * dx
        if self.corrected:
            # a splash: two surface particles lifted 1.5 dx (relaxed or plain correction)
            up = dim - 1
            top = np.flatnonzero(fluid)[np.argsort(pos[fluid, up])[-2:]]
            pos[top, up] += 1.5 * dx
        for a in range(dim):
            if self.periodic[a]:
                pos[:, a] = self.lo[a] + np.mod(pos[:, a] - self.lo[a], self.length[a])
        vel = st.vel.copy()
        vel[fluid, :dim] = rng.normal(0.0, 0.3, (fluid.sum(), dim))
        rho = self.rho0 * (1 + rng.uniform(-0.02, 0.02, n))
        st.pos[:] = pos
        st.vel[:] = vel
        st.rho[:] = rho  # wall rows: the "previous" wall densities pass A reads
        if heat:
            temp = st.temp.copy()
            temp[fluid] = rng.uniform(290.0, 380.0, fluid.sum())
            adiabatic = (~fluid) & (st.fixed_temp == 0)
            temp[adiabatic] = rng.uniform(290.0, 380.0, adiabatic.sum())
            st.temp[:] = temp
        # inputs, by particle id
        self.pos, self.vel, self.rho_in = st.by_id("pos"), st.by_id("vel"), st.by_id("rho")
        self.mass, self.kind = st.by_id("mass"), st.by_id("kind")
        self.to_surface, self.fixed = st.by_id("to_surface"), st.by_id("fixed_temp")
        self.temp_in = st.by_id("temp")

        sim.evaluate(with_gradient=True)
        self.out = {k: st.by_id(k) for k in ("pos", "vel", "kind", "to_surface", "drho", "acc", "p", "rho", "vvisc",
                                              "eta", "shear_rate", "stress", "stress_t", "temp", "tghost", "dtemp",
                                              "kernel_correction", "ghost_fitted")}
        assert np.array_equal(self.out["pos"], self.pos) and np.array_equal(self.out["kind"], self.kind)
        self._pairs()

    def _pairs(self):
        """Every pair within h (minimum image on periodic axes), its F_ij and W shape."""
        d = self.pos[:, None, :] - self.pos[None, :, :]  # r_ij = x_i - x_j
        self.rij = self._wrap(d)
        r = np.linalg.norm(self.rij, axis=-1)
        self.near = (r < self.h) & ~np.eye(len(r), dtype=bool)
        q = np.where(self.near, r / self.h, 1.0)
        _check_kernel(self.kernel, self.dim)
        sigma = _SIGMA[self.kernel][self.dim]
        assert math.isclose(sigma / self.h ** (self.dim + 2), self.sim.derived.kernel_gradient_sigma, rel_tol=1e-14)
        self.F = np.where(self.near, sigma / self.h ** (self.dim + 2) * _dshape_over_q(self.kernel, self.dim, q), 0.0)
        self.fluid = self.kind == FLUID
        self.wall = self.kind == WALL
        # walls with a fluid particle within h
        self.wall_near_fluid = self.wall & (self.near & self.fluid[None, :]).any(axis=1)
        self.reach = self._fluid_in_reach()

    def _wrap(self, d):
        d = d.copy()
        for a in range(3):
            if self.periodic[a]:
                d[..., a] -= self.length[a] * np.round(d[..., a] / self.length[a])
        return d

    def _fluid_in_reach(self):
        """Rows with a fluid particle in their neighbourhood of cells (sphflow.engine.neighbours: cells
        of at least h/2 tiling the domain, neighbours within two cells): walls outside it are
        skipped by the engine (p = 0, ghost = own velocity, zero gradient)."""
        ncell = np.ones(3, np.int64)
        ncell[: self.dim] = np.maximum(1, np.floor(self.length[: self.dim] / self.h * 2 * (1 + 1e-12)))
        idx = np.minimum(np.floor((self.pos - self.lo) / self.length * ncell).astype(np.int64), ncell - 1)
        gap = np.abs(idx[:, None, :] - idx[None, :, :])
        gap = np.where(self.periodic, np.minimum(gap, ncell - gap), gap)
        close = np.all(gap <= 2, axis=-1)
        return (close & self.fluid[None, :]).any(axis=1)


_CACHE: dict[str, Case] = {}


def _case(name: str) -> Case:
    if name not in _CACHE:
        _CACHE[name] = Case(name)
    return _CACHE[name]


@pytest.fixture(params=list(CASES), scope="module")
def case(request) -> Case:
    return _case(request.param)


@pytest.fixture(params=[name for name, spec in CASES.items() if spec[4]], scope="module")
def heat_case(request) -> Case:
    """The cases with the heat model."""
    return _case(request.param)


def assert_close(engine, reference, what, rows=None):
    engine, reference = np.asarray(engine, float), np.asarray(reference, float)
    if rows is not None:
        engine, reference = engine[rows], reference[rows]
    scale = np.max(np.abs(reference)) if reference.size else 0.0
    err = np.max(np.abs(engine - reference)) if reference.size else 0.0
    worst = np.unravel_index(np.argmax(np.abs(engine - reference)), engine.shape) if reference.size else None
    assert err <= RTOL * max(scale, 1e-300), (
        f"{what}: max |engine - reference| = {err:.3e}, {err / max(scale, 1e-300):.2e} of the scale "
        f"{scale:.3e} (worst at {worst}: engine {engine[worst]!r}, reference {reference[worst]!r})"
    )
    return err / max(scale, 1e-300)


def rel_gap(a, b, rows=None):
    """``max |a - b| / max |b|``: how far a variant of a reference lies from it."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if rows is not None:
        a, b = a[rows], b[rows]
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


# ---------------------------------------------------------------------------- references


def _basis(off: np.ndarray, dim: int) -> np.ndarray:
    """Monomials of degree 1 and 2 of offsets (k, 3), no constant."""
    x, y, z = off[:, 0], off[:, 1], off[:, 2]
    if dim == 2:
        cols = [x, y, x * x, x * y, y * y]
    else:
        cols = [x, y, z, x * x, y * y, z * z, x * y, x * z, y * z]
    return np.stack(cols, axis=1)


# Fits whose moment matrix (offsets in units of h) has a condition number below WELL are
# compared at RTOL; above SINGULAR (fewer fluid particles than unknowns, cond ~1e17) the
# engine must keep the wall velocity. In between the engine's pivot test (relative pivot
# 1e-8) may go either way, and a solved fit carries round-off ~1e-16 cond: there either
# outcome is accepted (the wall value, or the reference within 1e-14 cond of the scale).
WELL, SINGULAR = 1e6, 1e12


def _fit(B, wgt, values):
    """Weighted least squares ``B c = values`` (weights ``wgt``): the coefficients and cond."""
    A = B.T @ (wgt[:, None] * B)
    cond = np.linalg.cond(A)
    if cond > SINGULAR:
        return None, cond
    rhs = B.T @ (wgt[:, None] * values.reshape(len(wgt), -1))
    return np.linalg.solve(A, rhs).reshape((B.shape[1],) + values.shape[1:]), cond


def reference_walls(c: Case, hydrostatic: bool = True) -> dict:
    """Adami et al. (2012) wall pressure and density with the hydrostatic term; ghost
    velocities by the quadratic least-squares fit at the mirror point; ghost temperatures
    of fixed-temperature walls by the linear fit; adiabatic walls' Shepard temperature.

    Returns the arrays (by particle id) and the condition number of each row's fits
    (0 where no fit is made: fluid rows, walls out of reach or with no surface)."""
    n, dim, h = len(c.kind), c.dim, c.h
    p_fluid = c.c0**2 * (c.rho_in - c.rho0)
    p = np.zeros(n)
    rho = c.rho_in.copy()
    vv = c.vel.copy()
    tg = c.temp_in.copy()
    temp = c.temp_in.copy()
    cond_v = np.zeros(n)
    cond_t = np.zeros(n)
    fitted = np.zeros(n, bool)
    fl = np.flatnonzero(c.fluid)
    volume = c.mass / c.rho_in
    for w in np.flatnonzero(c.wall):
        p[w], rho[w] = 0.0, c.rho0
        # pressure: r_wf = x_w - x_f; W's normalisation cancels in the ratio
        r = c.rij[w, fl]
        dist = np.linalg.norm(r, axis=1)
        sel = dist < h
        wgt = _shape(c.kernel, dim, dist[sel] / h)
        if wgt.sum() > 0:
            hydro = c.gravity @ np.sum((c.rho_in[fl][sel] * wgt)[:, None] * r[sel], axis=0)
            pw = (np.sum(p_fluid[fl][sel] * wgt) + hydrostatic * hydro) / wgt.sum()
            p[w], rho[w] = pw, c.rho0 + pw / c.c0**2
            if c.heat_on and c.fixed[w] == 0:
                temp[w] = np.sum(c.temp_in[fl][sel] * wgt) / wgt.sum()
        # ghost velocity
        s = c.to_surface[w]
        if not c.reach[w] or not np.any(s != 0):
            continue
        mirror = c.pos[w] + 2 * s
        if np.any((~c.periodic) & ((mirror < c.lo) | (mirror > c.lo + c.length))):
            continue  # mirror point off the grid: the wall velocity stays
        d = c._wrap(c.pos[fl] - mirror)  # x_j - x_m, nearest image
        dist = np.linalg.norm(d, axis=1)
        sel = dist < h
        cond_v[w] = cond_t[w] = np.inf
        if sel.sum() == 0:
            continue
        wgt = volume[fl][sel] * _shape(c.kernel, dim, dist[sel] / h)
        off = (d[sel] + s) / h  # (x_j - x_s) / h, with x_s = x_w + s = x_m - s
        B = _basis(off, dim)
        at_wall = _basis((-s / h)[None, :], dim)[0]  # x_w - x_s = -s
        if c.heat_on and c.fixed[w] != 0:
            grad, cond_t[w] = _fit(B[:, :dim], wgt, c.temp_in[fl][sel] - c.temp_in[w])
            if grad is not None:
                tg[w] = c.temp_in[w] + at_wall[:dim] @ grad
        coef, cond_v[w] = _fit(B, wgt, c.vel[fl][sel] - c.vel[w])
        if coef is not None:
            vv[w] = c.vel[w] + at_wall @ coef
            fitted[w] = True
    return {"p": p, "rho": rho, "vvisc": vv, "tghost": tg, "temp": temp, "cond_v": cond_v, "cond_t": cond_t,
            "fitted": fitted}


def assert_fit(engine, reference, fallback, cond, what):
    """Wall rows of a fitted ghost value: strict where well conditioned, the fallback where
    singular, either where the conditioning is marginal (see WELL, SINGULAR)."""
    engine, reference, fallback = (np.asarray(a, float).reshape(len(cond), -1) for a in (engine, reference, fallback))
    well = cond < WELL
    assert_close(engine, reference, what + " (well-conditioned fits and rows without a fit)", well)
    scale = np.max(np.abs(reference[well]))
    singular = cond > SINGULAR
    assert np.array_equal(engine[singular], fallback[singular]), what + ": a singular fit must keep the wall value"
    for w in np.flatnonzero(~well & ~singular):
        kept = np.array_equal(engine[w], fallback[w])
        near = np.max(np.abs(engine[w] - reference[w])) <= 1e-14 * cond[w] * scale
        assert kept or near, f"{what}, row {w} (cond {cond[w]:.1e}): engine {engine[w]}, reference {reference[w]}"
    return int(well.sum()), int((~well & ~singular).sum()), int(singular.sum())


def reference_pass_a(c: Case, vvisc: np.ndarray, diffusion: bool = True, quadratic: bool = True):
    """drho/dt (continuity + Molteni & Colagrossi), grad v from ``vvisc``, D, |D|, eta, S, T;
    ``quadratic = False`` leaves out the quadratic fit of ``kernel_correction = "quadratic"``."""
    h = c.h
    vol = c.mass / c.rho_in  # pass A reads the walls' stored densities
    F, rij = c.F, c.rij
    vij = c.vel[:, None, :] - c.vel[None, :, :]
    grad_w = F[..., None] * rij  # grad_i W_ij
    drho = c.rho_in * np.einsum("j,ijk,ijk->i", vol, vij, grad_w)
    # delta-SPH: delta h_std c0 sum_j psi_ij . grad_i W_ij V_j, psi_ij = 2 (rho_j - rho_i) (x_j - x_i) / |x_j - x_i|^2,
    # over fluid neighbours (wall densities are extrapolated, not transported)
    delta, hs = c.scenario.numerics.density_diffusion, 0.5 * h
    r2 = np.where(c.near, np.einsum("ijk,ijk->ij", rij, rij), 1.0)
    psi = 2 * (c.rho_in[None, :] - c.rho_in[:, None])[..., None] * (-rij) / r2[..., None]
    drho += diffusion * delta * hs * c.c0 * np.einsum("j,ijk,ijk->i", vol * c.fluid, psi, grad_w)
    drho[~c.fluid] = 0.0
    # velocity gradient (grad v)_ab = d v_a / d x_b = sum_j V_j (v_j - v_i)_a (grad_i W_ij)_b,
    # with the kernel correction (B_i grad_i W_ij)_b on fluid rows
    dv = vvisc[None, :, :] - vvisc[:, None, :]
    G = np.einsum("j,ija,ijb->iab", vol, dv, grad_w)
    G = np.einsum("iac,icb->iab", G, reference_correction(c))
    if quadratic and c.scenario.numerics.kernel_correction == "quadratic":
        G = reference_quadratic_gradient(c, vvisc, G)
    D = G + np.transpose(G, (0, 2, 1))
    shear = np.sqrt(0.5 * np.einsum("iab,iba->i", D, D))
    eta = law_viscosity(c.rheology, c.law_params, shear)
    eta[c.wall & ~c.wall_near_fluid] = 0.0  # in no pair; out of the largest viscosity
    skip = c.wall & ~c.reach  # walls with no fluid in reach: not evaluated
    shear[skip] = 0.0
    S = eta[:, None, None] * D
    stress = np.stack([S[:, 0, 0], S[:, 1, 1], S[:, 2, 2], S[:, 0, 1], S[:, 0, 2], S[:, 1, 2]], axis=1)
    stress_t = (eta[:, None, None] * np.transpose(G, (0, 2, 1))).reshape(-1, 9)
    return drho, shear, eta, stress, stress_t


def reference_correction(c: Case) -> np.ndarray:
    """Bonet & Lok's ``B_i = M_i^-1``, ``M_i = -sum_j V_j F_ij r_ij (x) r_ij`` (the pass-A
    densities), relaxed to ``w B + (1 - w) I`` with ``w = (lam_min(M) - 0.2) / 0.2`` in [0, 1]
    on fluid rows (the in-plane block in 2D); the identity elsewhere and when switched off."""
    n, d = len(c.pos), c.dim
    out = np.tile(np.eye(3), (n, 1, 1))
    if not c.corrected:
        return out
    vol = c.mass / c.rho_in
    m = -np.einsum("j,ij,ija,ijb->iab", vol, c.F, c.rij, c.rij)[:, :d, :d]
    for i in np.flatnonzero(c.fluid):
        w = np.clip((np.linalg.eigvalsh(m[i]).min() - 0.2) / 0.2, 0.0, 1.0)
        if w > 0:
            out[i, :d, :d] = w * np.linalg.inv(m[i]) + (1 - w) * np.eye(d)
    return out


def reference_quadratic_gradient(c: Case, vvisc, linear):
    """The 2D velocity gradient of the quadratic weighted least-squares fit
    ``v_j - v_i = g (x_j - x_i) + (x_j - x_i)^T H (x_j - x_i) / 2`` (weights ``-V_j F_ij``),
    solved here as the whole 5x5 normal equations, on fluid rows whose moment's smallest
    eigenvalue is at least 0.4 (``linear``, the B-corrected gradient, elsewhere); blended
    ``g1 + w (g - g1)`` with ``w = (lam_min(C) / h^2 - 5e-4) / 5e-4`` in [0, 1], ``C`` the
    Schur complement of the curvature block."""
    out = linear.copy()
    vol = c.mass / c.rho_in
    for i in np.flatnonzero(c.fluid):
        nb = c.near[i]
        r = c.rij[i, nb, :2]
        w = -vol[nb] * c.F[i, nb]
        if np.linalg.eigvalsh(np.einsum("j,ja,jb->ab", w, r, r)).min() < 0.4:
            continue
        p = np.c_[-r, 0.5 * r[:, 0] ** 2, r[:, 0] * r[:, 1], 0.5 * r[:, 1] ** 2]
        a = np.einsum("j,ja,jb->ab", w, p, p)
        schur = a[2:, 2:] - a[2:, :2] @ np.linalg.solve(a[:2, :2], a[:2, 2:])
        blend = np.clip((np.linalg.eigvalsh(schur).min() / c.h**2 - 5e-4) / 5e-4, 0.0, 1.0)
        dv = vvisc[nb, :2] - vvisc[i, :2]
        fit = np.linalg.solve(a, np.einsum("j,ja,jc->ac", w, p, dv))  # (5, 2): g rows, then H
        out[i, :2, :2] = linear[i, :2, :2] + blend * (fit[:2].T - linear[i, :2, :2])
    return out


def reference_pair_viscosity(c: Case, eta, shear=None, stress_t=None, vvisc=None):
    """The Morris pair viscosity: eta_i + eta_j, or 2x their harmonic or geometric mean, or
    2 eta(g_ij) at the pair's shear rate g_ij = (|D|_i + |D|_j)/2 |v_j - v_i| / |G r_ij|,
    G = (G_i + G_j)/2 read from T = eta G^T, the ratio clipped to [0.5, 2] and 1 where
    |G r_ij| <= 0.1 |G| r or an eta is 0."""
    ei, ej = eta[:, None], eta[None, :]
    if c.viscosity_mean == "pair_shear_rate":
        safe = np.where(eta > 0, eta, 1.0)
        g = np.transpose(stress_t.reshape(-1, 3, 3), (0, 2, 1)) / safe[:, None, None]  # G_ab
        gm = 0.5 * (g[:, None] + g[None, :])
        pred = np.linalg.norm(np.einsum("ijab,ijb->ija", gm, c.rij), axis=-1)
        actual = np.linalg.norm(vvisc[None, :, :] - vvisc[:, None, :], axis=-1)
        gnorm = np.sqrt(np.einsum("ijab,ijab->ij", gm, gm))
        use = (ei > 0) & (ej > 0) & (pred > 0.1 * gnorm * np.linalg.norm(c.rij, axis=-1))
        ratio = np.where(use, np.clip(actual / np.where(use, pred, 1.0), 0.5, 2.0), 1.0)
        rate = 0.5 * (shear[:, None] + shear[None, :]) * ratio
        return 2 * law_viscosity(c.rheology, c.law_params, rate.ravel()).reshape(rate.shape)
    if c.viscosity_mean == "harmonic":
        return np.where(ei + ej > 0, 4 * ei * ej / np.where(ei + ej > 0, ei + ej, 1.0), 0.0)
    if c.viscosity_mean == "geometric":
        return 2 * np.sqrt(ei * ej)
    return ei + ej


def reference_nested_share(c: Case, eta) -> np.ndarray:
    """``min(eta_i, min_j eta_ij) / eta_i`` on fluid rows over the neighbours with a
    viscosity (1 on walls, without the cap, for the pair shear rate's mean, or where
    ``eta_i = 0``)."""
    if c.viscosity_mean == "pair_shear_rate":
        return np.ones_like(eta)
    pair = np.where(c.near & (eta[None, :] > 0), reference_pair_viscosity(c, eta), np.inf)
    low = np.minimum(eta, pair.min(axis=1))
    return np.where(c.fluid & (eta > 0), low / np.where(eta > 0, eta, 1.0), 1.0)


def reference_pass_b(c: Case, rho, p, vvisc, eta, stress, stress_t, monaghan: bool = True, shear=None):
    """dv/dt of fluid rows: pressure, the viscous scheme, Monaghan (1992) viscosity, gravity."""
    h, F, rij = c.h, c.F, c.rij
    m = c.mass
    grad_w = F[..., None] * rij
    pr = p / rho**2
    acc = -np.einsum("j,ij,ijk->ik", m, pr[:, None] + pr[None, :], grad_w)
    # Monaghan (1992): Pi_ij = -alpha c0 mu_ij / rho_bar_ij for v_ij . r_ij < 0, with
    # mu_ij = h_std v_ij . r_ij / (r^2 + 0.01 h_std^2) (the docstring's "h_std mu_ij" with mu_ij
    # written without its h_std) and h_std = h / 2
    alpha, hs = c.scenario.numerics.artificial_viscosity, 0.5 * h
    # a wall neighbour with its own velocity
    vij = c.vel[:, None, :] - c.vel[None, :, :]
    vr = np.einsum("ijk,ijk->ij", vij, rij)
    mu = hs * vr / (np.einsum("ijk,ijk->ij", rij, rij) + 0.01 * hs**2)
    rho_bar = 0.5 * (rho[:, None] + rho[None, :])
    pi = np.where(vr < 0, -alpha * c.c0 * mu / rho_bar, 0.0)
    acc -= monaghan * np.einsum("j,ij,ijk->ik", m, pi, grad_w)
    inv = m[None, :] / (rho[:, None] * rho[None, :])
    names = {v: k for k, v in VISCOUS_SCHEMES.items()}
    scheme = names[c.scheme]
    # viscous pair terms with the corrected kernel gradient F_ij (B_i + B_j)/2 r_ij (B_i alone
    # for a wall neighbour) with kernel_correction "full"; "gradient" corrects pass A only
    b = reference_correction(c) if c.pair_corrected else np.tile(np.eye(3), (len(c.pos), 1, 1))
    b_pair = np.where(c.fluid[None, :, None, None], 0.5 * (b[:, None] + b[None, :]), b[:, None])
    grad_w = F[..., None] * np.einsum("ijab,ijb->ija", b_pair, rij)
    if scheme in ("morris", "morris_full"):
        # Morris et al. (1997) eq. (8): sum_j m_j (eta_i + eta_j) (r . grad W) / (rho_i rho_j r^2) v_ij
        r2 = np.where(c.near, np.einsum("ijk,ijk->ij", rij, rij), 1.0)
        rgw = np.einsum("ijk,ijk->ij", rij, grad_w) / r2
        vvij = vvisc[:, None, :] - vvisc[None, :, :]
        acc += np.einsum("ij,ij,ijk->ik", inv * reference_pair_viscosity(c, eta, shear, stress_t, vvisc), rgw, vvij)
    if scheme == "morris_full":
        # the nested term's viscosity capped by the particle's Morris pair viscosities
        # with the correction in the pair terms as T_i B_i + T_j B_j (the identity on walls)
        T = stress_t.reshape(-1, 3, 3) * reference_nested_share(c, eta)[:, None, None]
        tb = np.einsum("iab,ibc->iac", T, b)
        acc += np.einsum("ij,ijab,ijb->ia", inv, tb[:, None] + tb[None, :], F[..., None] * rij)
    if scheme == "stress_tensor":
        s = stress
        S = np.stack([s[:, [0, 3, 4]], s[:, [3, 1, 5]], s[:, [4, 5, 2]]], axis=1)
        acc += np.einsum("ij,ijab,ijb->ia", inv, S[:, None] + S[None, :], grad_w)
    acc += c.gravity
    acc[~c.fluid] = 0.0
    return acc


def reference_heat(c: Case, rho, tghost, ambient: bool = True):
    """rho c_p dT/dt = 2 k sum_j V_j (T_i - T_j) F_ij (fluid and fixed walls) + 2 h_a |grad c| (T_a - T_i)."""
    hm = c.scenario.heat
    vol = c.mass / rho
    conducting = c.fluid | (c.fixed != 0)
    lap = np.einsum("j,ij,ij->i", vol * conducting, c.F, tghost[:, None] - tghost[None, :])
    grad_c = np.einsum("j,ijk->ik", vol, c.F[..., None] * c.rij)
    surface = 2 * np.linalg.norm(grad_c, axis=1)  # surface per volume: 2 |grad c|
    q = 2 * hm.conductivity * lap + ambient * hm.ambient_exchange * surface * (hm.ambient_temperature - tghost)
    out = q / (rho * hm.heat_capacity)
    out[~c.fluid] = 0.0
    return out


# ---------------------------------------------------------------------------- tests


def test_scheme_switch(case):
    """Simulation runs morris_full as plain Morris for Newtonian laws (runner.py); the
    references below follow ``sim.scheme``."""
    asked = case.scenario.numerics.viscous_scheme
    expect = "morris" if asked == "morris_full" and case.rheology == "newtonian" else asked
    assert case.scheme == VISCOUS_SCHEMES[expect]


def test_wall_pressure_and_density(case):
    """Adami 2012 eq. (27) with the hydrostatic term; rho_w from the inverted EOS; fluid p = c^2 (rho - rho0)."""
    ref = reference_walls(case)
    out = case.out
    assert_close(out["p"], ref["p"], "wall pressure", case.wall)
    assert_close(out["rho"], ref["rho"], "wall density", case.wall)
    assert_close(out["p"], case.c0**2 * (case.rho_in - case.rho0), "fluid pressure", case.fluid)
    assert np.array_equal(out["rho"][case.fluid], case.rho_in[case.fluid])  # no drift in evaluate
    # the hydrostatic term is visible far above the tolerance (else it could go missing unseen)
    assert rel_gap(reference_walls(case, hydrostatic=False)["p"], ref["p"], case.wall) > 1e3 * RTOL


def test_ghost_velocity_and_temperature(case, request):
    """Ghost velocities (quadratic fit at the mirror point; the wall velocity where singular
    or out of reach), fluid rows' own velocity; ghost temperatures (linear fit) of fixed
    walls and the Shepard temperature of adiabatic ones."""
    ref = reference_walls(case)
    out, wall = case.out, case.wall
    assert_fit(out["vvisc"][wall], ref["vvisc"][wall], case.vel[wall], ref["cond_v"][wall], "ghost velocity")
    # the fit's gradient at the wall particle, where both solved the fit
    both = wall & ref["fitted"] & (out["ghost_fitted"] == 1)
    assert np.array_equal(out["ghost_fitted"][wall & (ref["cond_v"] < WELL) & (ref["cond_v"] > 0)], 
                          ref["fitted"][wall & (ref["cond_v"] < WELL) & (ref["cond_v"] > 0)].astype(int))
    assert not out["ghost_fitted"][wall & (ref["cond_v"] > SINGULAR)].any()
    well = both & (ref["cond_v"] < WELL)
    assert well.sum() > 0
    assert np.array_equal(out["vvisc"][case.fluid], case.vel[case.fluid])
    # the fit is exercised, not only its fallback
    assert np.sum(wall & (ref["cond_v"] > 0) & (ref["cond_v"] < WELL)) > 0.5 * case.wall_near_fluid.sum()
    if case.heat_on:
        fixed = wall & (case.fixed != 0)
        assert_fit(out["tghost"][fixed], ref["tghost"][fixed], case.temp_in[fixed], ref["cond_t"][fixed],
                   "ghost temperature")
        assert np.array_equal(out["tghost"][~fixed], case.temp_in[~fixed])
        assert_close(out["temp"], ref["temp"], "adiabatic wall temperature (fixed walls: their own)", wall)
        assert np.sum(fixed & (ref["cond_t"] > 0) & (ref["cond_t"] < WELL)) > 0


def test_density_rate_and_gradient(case):
    """Pass A from the engine's (checked) ghost velocities: drho/dt, |D|, eta, S, T."""
    out = case.out
    drho, shear, eta, stress, stress_t = reference_pass_a(case, out["vvisc"])
    assert_close(out["drho"], drho, "drho/dt")
    assert rel_gap(reference_pass_a(case, out["vvisc"], diffusion=False)[0], drho) > 1e3 * RTOL
    if case.scenario.numerics.kernel_correction == "quadratic":  # the curvature terms are visible
        assert rel_gap(reference_pass_a(case, out["vvisc"], quadratic=False)[1], shear) > 1e3 * RTOL
    # the ghost velocities matter: the gradient from the walls' own velocities is far off
    assert rel_gap(reference_pass_a(case, out["vel"])[3], stress) > 1e3 * RTOL
    # walls with fluid in reach but none within h are in no pair; their |D| is an
    # by-product of the cell search (it sums wall neighbours only): compare where read
    read = case.fluid | case.wall_near_fluid | ~case.reach
    assert_close(out["shear_rate"], shear, "|D|", read)
    assert_close(out["eta"], eta, "eta")
    assert_close(out["stress"], stress, "S = eta D")
    if case.scheme == VISCOUS_SCHEMES["morris_full"] or case.viscosity_mean == "pair_shear_rate":
        assert_close(out["stress_t"], stress_t, "eta (grad v)^T")
    else:  # no reader: the array is not written (its memory never touched)
        assert not out["stress_t"].any()
    if case.rheology == "mendes_dutra":  # a spread of viscosities: the law is exercised
        e = eta[case.fluid]
        assert e.max() > 1.5 * e.min()


def test_kernel_correction(case):
    """B_i against its reference; with the correction on, the displaced cloud with a splash
    exercises full and relaxed (or plain) rows, and B_i makes the gradient of a linear
    field exact on the fully corrected ones."""
    if not case.corrected:  # the array is then not written (nothing reads it)
        return
    b = reference_correction(case)
    six = np.stack([b[:, 0, 0], b[:, 1, 1], b[:, 2, 2], b[:, 0, 1], b[:, 0, 2], b[:, 1, 2]], axis=1)
    assert_close(case.out["kernel_correction"], six, "B")
    d = case.dim
    vol = case.mass / case.rho_in
    m = -np.einsum("j,ij,ija,ijb->iab", vol, case.F, case.rij, case.rij)[:, :d, :d]
    lam = np.array([np.linalg.eigvalsh(m[i]).min() for i in np.flatnonzero(case.fluid)])
    assert (lam >= 0.4).any()
    if case.name.startswith("2d_box"):  # a free surface with room above it (in the 3D box the
        # lid is within h of any splash, in the channel there is no surface: all rows in full)
        assert (lam < 0.4).any(), np.sort(lam)[:4]
    full = np.flatnonzero(case.fluid)[lam >= 0.4]
    grad_w = case.F[..., None] * case.rij
    a = np.arange(1, 10, dtype=float).reshape(3, 3)[:, :d]  # v = a x
    dv = -np.einsum("ab,ijb->ija", a, case.rij[..., :d])  # v_j - v_i
    g = np.einsum("j,ija,ijb->iab", vol, dv, grad_w)[:, :, :d]
    g = np.einsum("iac,icb->iab", g, b[:, :d, :d])
    assert np.abs(g[full] - a[None]).max() < 1e-10 * np.abs(a).max()


def test_accelerations(case):
    """Pass B from the engine's (checked) wall pressures, densities, ghost velocities and stresses."""
    out = case.out
    rho = np.where(case.fluid, case.rho_in, out["rho"])  # walls: the density the wall step set
    acc = reference_pass_b(case, rho, out["p"], out["vvisc"], out["eta"], out["stress"], out["stress_t"],
                           shear=out["shear_rate"])
    assert_close(out["acc"], acc, "dv/dt")
    args = (case, rho, out["p"], out["vvisc"], out["eta"], out["stress"], out["stress_t"])
    assert rel_gap(reference_pass_b(*args, monaghan=False, shear=out["shear_rate"]), acc) > 1e3 * RTOL
    if case.scheme == VISCOUS_SCHEMES["morris_full"] and case.viscosity_mean != "pair_shear_rate":
        # the nested divergence is visible (pair_shear_rate reads G from T as well)
        assert rel_gap(reference_pass_b(*args[:6], 0 * out["stress_t"]), acc) > 1e3 * RTOL
        if case.viscosity_mean in ("geometric", "harmonic") and case.scenario.material.rheology.model != "newtonian":
            # and its cap binds somewhere (a mean below eta_i)
            assert reference_nested_share(case, out["eta"]).min() < 0.99


def test_heat_rates(heat_case):
    """Conduction over fluid and fixed-temperature walls (ghost temperatures) and the ambient exchange."""
    case = heat_case
    assert case.heat_on
    out = case.out
    rho = np.where(case.fluid, case.rho_in, out["rho"])
    dtemp = reference_heat(case, rho, out["tghost"])
    assert_close(out["dtemp"], dtemp, "dT/dt")
    assert rel_gap(reference_heat(case, rho, out["tghost"], ambient=False), dtemp) > 1e3 * RTOL
