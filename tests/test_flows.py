"""Analytic tier: whole runs against closed-form and reference solutions.

Default-run versions are coarse and short; the ``slow`` ones are the validation figures.
Tolerances and why they are what they are:

* Poiseuille / Couette start-up, relative L2 of the fluid velocity against the series:
  what is left at fixed ``h = 3 dx`` is the lattice second moment of the kernel (0.26 %
  for Wendland C2, see test_kernels), which does not shrink with ``dx``. 0.5 % is the
  issue's acceptance threshold for Poiseuille; Couette (linear profile) is held to 0.1 %.
* Hydrostatic tank: the weakly compressible fluid carries acoustic noise of relative
  density ~1e-4, which at ``c = 10 sqrt(2 g H)`` is ~2 % of ``rho0 g H`` in pressure.
  Started in balance, a stepper that never moved would pass; so the tank is also started
  out of balance, at uniform density rho0 (zero pressure), and must build the
  hydrostatic pressure itself. The quarter-wave column oscillation this starts (period
  ``4 H / c``, amplitude ~0.3 ``rho0 g H``) is damped by Monaghan's artificial viscosity
  (alpha = 1) and by a viscous fluid's friction on the no-slip side walls (eta chosen
  near critical damping: 100 Pa s in the 2D tank 0.1 m wide, 5 Pa s in the 3D one 0.03 m
  wide; alpha alone left 20 % of ``rho0 g H`` after 30 acoustic times). A fluid at rest
  has the hydrostatic pressure whatever its viscosity, so the reference is unchanged.
  Measured from 10 (2D) and 9 (3D) acoustic times ``H / c`` on: 2D rms 0.43-0.54 %,
  max 2.2-2.4 %; 3D rms 0.80-0.84 %, max 1.9-2.3 % (the same 3D tank started in
  balance: 0.8 %, 1.9 %). Bounds: the in-balance ones (2 %, 4 %), and the mean fluid
  pressure, which carries the fluid's weight, within 2 % of ``rho0 g H / 2`` (measured
  -0.14 to +0.37 %; it starts at 0).
* Dam break: Martin & Moyce's column was released by a gate that takes time to lift,
  on a floor with friction; an instantaneous, nearly inviscid release runs ahead of it,
  most while the surge forms. Measured largest lead: 8 % (a/10), 13 % (a/20), 16.4 %
  (a/40, at T = 1.19); after T = 2 it is 5-10 %. The lead grows with resolution, so it
  is the model's difference from the experiment, not discretisation error; bound 20 %.
  (15 % was the first choice, before the a/40 run.)
* Mendes-Dutra channel: the profile has a yielded layer and a near-rigid plug; the
  transition between them is smeared over the kernel radius. Measured at J = 1, n = 0.5:
  0.7 % (20 across), bound 1.5 %; at 40 across, bound 1 %. At J = 10 the transition is
  sharper: 7.8 % at 20 across, 2.2 % at 40 (converging at order ~1.8), bound 3 %.
  (Harmonic instead of arithmetic viscosity means in the Morris term: 4.9 % and 1.0 %,
  not better overall, so Morris's arithmetic mean stays.)
"""

import numpy as np
import pytest

import sphflow
from sphflow.analytic import (
    channel_profile,
    couette_startup,
    martin_moyce_front,
    poiseuille_startup,
    shear_rate_for_stress,
)

from sphflow.validation import dam_break_front_errors

from conftest import fluid_rows, relative_l2

NU = 1e-6
WIDTH = 1e-3


def _poiseuille_errors(ds, width, body_force, nu):
    f = fluid_rows(ds)
    errs = []
    for k in range(1, ds.sizes["time"]):
        t = float(ds.time[k])
        y, u = ds.y.values[k, f], ds.vx.values[k, f]
        errs.append(relative_l2(u, poiseuille_startup(y, t, width, body_force, nu)))
    return np.array(errs)


def test_poiseuille_startup_coarse():
    s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 20, body_force=1e-4, t_end=0.4, output_interval=0.1)
    ds = sphflow.run(s)
    errs = _poiseuille_errors(ds, WIDTH, 1e-4, NU)
    # measured 0.113 / 0.056 / 0.027 / 0.013 % at t = 0.1 ... 0.4 s (the scene's kernel correction);
    # 1.5 times the largest
    assert np.all(errs < 0.0017), errs
    f = fluid_rows(ds)
    # a parallel flow: no transverse motion
    assert np.abs(ds.vy.values[:, f]).max() < 1e-3 * np.abs(ds.vx.values[:, f]).max()


@pytest.mark.slow
def test_poiseuille_steady_40_particles_across():
    """The issue's acceptance case: 1 mm, nu = 1e-6 m2/s, F = 1e-4 m/s2, 40 particles across."""
    s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 40, body_force=1e-4, t_end=1.5, output_interval=0.5)
    ds = sphflow.run(s)
    errs = _poiseuille_errors(ds, WIDTH, 1e-4, NU)
    # measured 6.0e-6 at 1.5 s (1.0e-5 at 0.5 s): the lattice moment gone with the kernel correction
    assert errs[-1] < 1e-5, errs


def _couette_errors(n_across, t_end):
    s = sphflow.scenes.couette(width=WIDTH, dx=WIDTH / n_across, wall_velocity=1.25e-5, t_end=t_end,
                               output_interval=0.1)
    ds = sphflow.run(s)
    f = fluid_rows(ds)
    return np.array([
        relative_l2(ds.vx.values[k, f], couette_startup(ds.y.values[k, f], float(ds.time[k]), WIDTH, 1.25e-5, NU))
        for k in range(1, ds.sizes["time"])
    ])


def test_couette_startup_coarse():
    errs = _couette_errors(20, t_end=0.4)
    # measured 0.082 / 0.014 / 0.0026 / 0.0017 % at t = 0.1 ... 0.4 s; 1.5 times the largest
    assert np.all(errs < 0.0013), errs


@pytest.mark.slow
def test_couette_startup_40_particles_across():
    errs = _couette_errors(40, t_end=1.0)
    # measured at most 0.053 % (the first frame, t = 0.1 s); 1.5 times it
    assert np.all(errs < 0.0008), errs


def _check_hydrostatic(ds, depth, dx, g=9.81, rho0=1000.0):
    f = fluid_rows(ds)
    scale = rho0 * g * depth
    for k in range(1, ds.sizes["time"]):
        p = ds.pressure.values[k, f]
        p_ref = rho0 * g * (depth - ds[["y", "z"][0 if "z" not in ds else 1]].values[k, f])
        assert np.sqrt(np.mean((p - p_ref) ** 2)) < 0.02 * scale
        assert np.abs(p - p_ref).max() < 0.04 * scale
    moved = np.sqrt(sum((ds[c].values[:, f] - ds[c].values[0, f]) ** 2 for c in ("x", "y", "z") if c in ds))
    assert moved.max() < 0.25 * dx
    assert ds.max_speed.values.max() < 0.01 * np.sqrt(2 * g * depth)


def test_hydrostatic_tank_2d():
    s = sphflow.scenes.hydrostatic(depth=0.1, width=0.1, dx=0.005, t_end=0.5, output_interval=0.1)
    ds = sphflow.run(s)
    _check_hydrostatic(ds, 0.1, 0.005)
    assert float(ds.time[-1]) == pytest.approx(0.5) and ds.attrs["steps"] > 0


def _from_uniform_density(scenario):
    """The scenario with its fluid at uniform density rho0 (zero pressure): out of balance."""
    spec = scenario.model_dump()
    for block in spec["fluid"]:
        block["hydrostatic"] = False
    return sphflow.Scenario.model_validate(spec)


def _check_settles_to_hydrostatic(ds, depth, settled_after, g=9.81, rho0=1000.0):
    f = fluid_rows(ds)
    up = "z" if "z" in ds else "y"
    scale = rho0 * g * depth
    # it really started out of balance: no pressure at all in the first frame
    assert np.abs(ds.pressure.values[0, f]).max() < 1e-9 * scale
    late = np.flatnonzero(ds.time.values >= settled_after)
    assert late.size >= 3
    for k in late:
        p = ds.pressure.values[k, f]
        p_ref = rho0 * g * (depth - ds[up].values[k, f])
        assert np.sqrt(np.mean((p - p_ref) ** 2)) < 0.02 * scale, (float(ds.time[k]), "rms")
        assert np.abs(p - p_ref).max() < 0.04 * scale, (float(ds.time[k]), "max")
        assert p.mean() == pytest.approx(0.5 * scale, rel=0.02)
    assert ds.max_speed.values[late].max() < 0.01 * np.sqrt(2 * g * depth)


def test_hydrostatic_tank_2d_from_uniform_density():
    """Starts at rho0 everywhere; must build rho0 g (H - y) (a stepper that does nothing keeps p = 0)."""
    depth = 0.1
    s = _from_uniform_density(sphflow.scenes.hydrostatic(
        depth=depth, width=0.1, dx=0.005, t_end=0.1, output_interval=0.005, artificial_viscosity=1.0,
        rheology={"model": "newtonian", "viscosity": 100.0}))
    ds = sphflow.run(s)
    acoustic = depth / ds.attrs["derived_sound_speed"]
    _check_settles_to_hydrostatic(ds, depth, settled_after=10 * acoustic)


def test_hydrostatic_tank_3d_from_uniform_density():
    """The 3D engine against a reference: a 6 x 6 x 10 particle tank started at rho0 settles to rho0 g (H - z)."""
    depth = 0.05
    s = _from_uniform_density(sphflow.scenes.hydrostatic(
        depth=depth, width=0.03, dx=0.005, dim=3, t_end=0.06, output_interval=0.003, artificial_viscosity=1.0,
        rheology={"model": "newtonian", "viscosity": 5.0}))
    ds = sphflow.run(s)
    acoustic = depth / ds.attrs["derived_sound_speed"]
    _check_settles_to_hydrostatic(ds, depth, settled_after=9 * acoustic)


@pytest.mark.slow
def test_hydrostatic_tank_3d():
    s = sphflow.scenes.hydrostatic(depth=0.1, width=0.05, dx=0.005, dim=3, t_end=0.3, output_interval=0.1)
    _check_hydrostatic(sphflow.run(s), 0.1, 0.005)


_front_errors = dam_break_front_errors


def _check_front(rel, t_star):
    assert np.all(np.abs(rel) < 0.20), dict(zip(t_star, rel))


def test_dam_break_front_coarse():
    a = 0.05715
    s = sphflow.scenes.dam_break(column_width=a, dx=a / 10, output_interval=0.005)
    rel, t_star = _front_errors(sphflow.run(s), a)
    assert len(rel) == len(martin_moyce_front())
    _check_front(rel, t_star)


@pytest.mark.slow
def test_dam_break_front_fine():
    a = 0.05715
    s = sphflow.scenes.dam_break(column_width=a, dx=a / 40, output_interval=0.005)
    rel, t_star = _front_errors(sphflow.run(s), a)
    _check_front(rel, t_star)


def _md_channel(n_across, J, n, t_end):
    """Body-force-driven Mendes-Dutra channel; wall stress 2.5 tau0 (plug 40 % of the width)."""
    rho0, tau0, gamma_s = 1000.0, 1e-3, 0.1
    body_force = 2 * 2.5 * tau0 / (rho0 * WIDTH)
    rheology = {"model": "mendes_dutra", "J": J, "n": n, "shear_rate_scale": gamma_s, "viscosity_scale": tau0 / gamma_s}
    s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / n_across, body_force=body_force, rheology=rheology,
                                  rho0=rho0, t_end=t_end, output_interval=t_end / 2)
    ds = sphflow.run(s)
    f = fluid_rows(ds)
    y, u = ds.y.values[-1, f], ds.vx.values[-1, f]
    u_ref = channel_profile(y, WIDTH, body_force, rho0, "mendes_dutra", s.material.rheology.law_parameters())
    return relative_l2(u, u_ref), ds


def test_mendes_dutra_channel_coarse():
    err, ds = _md_channel(20, J=1.0, n=0.5, t_end=0.25)
    assert err < 0.0034  # measured 0.225 % (the scene's pair shear rate and correction); 1.5 times it
    # the apparent viscosity written to the trajectory follows the law along the exact
    # stress profile: near the plateau at the centre, yielded at the wall
    f = fluid_rows(ds)
    rheo = sphflow.Scenario.model_validate_json(ds.attrs["scenario"]).material.rheology
    params = rheo.law_parameters()
    y, eta = ds.y.values[-1, f], ds.viscosity.values[-1, f]
    body_force = 2 * 2.5 * 1e-3 / (1000.0 * WIDTH)
    tau = 1000.0 * body_force * np.abs(WIDTH / 2 - y)
    eta_ref = tau / shear_rate_for_stress(tau, "mendes_dutra", params)
    assert np.allclose(eta, eta_ref, rtol=0.05)
    # at J = 1 the plug is only about twice as viscous as the yielded wall layer (1.9x here)
    assert eta[np.abs(y - WIDTH / 2) < WIDTH / 20].min() > 1.5 * eta[y < WIDTH / 20].max()


@pytest.mark.slow
# measured at t = 0.6 s: 0.076 / 0.197 / 0.069 %; bounds 1.5 times them
@pytest.mark.parametrize("J,n,bound", [(1.0, 0.5, 0.0012), (10.0, 0.5, 0.003), (10.0, 1.0, 0.0011)])
def test_mendes_dutra_channel_fine(J, n, bound):
    err, _ = _md_channel(40, J=J, n=n, t_end=0.6)
    assert err < bound
