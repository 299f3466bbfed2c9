"""Heat conduction and temperature-dependent rheology against closed-form references.

* A 1D temperature step in a doubly periodic fluid at rest against the erfc solution
  (with its periodic images): measured max error 0.10 K of a 100 K step at 50 particles
  across the period, 0.07 K at 100; the tolerance, 0.3 K, is three times the measured
  error at the tested resolution (the discrete Laplacian's lattice error, first order in
  time by forward Euler).
* The steady linear profile between two walls held at 400 K and 300 K: measured max
  error 0.003 K (the walls' ghost temperatures put the Dirichlet condition on the wall
  surface); tolerance 0.05 K. With wall particles simply at the wall temperature the
  slope was 5.5 % short at 20 across, so this test tells the two apart.
* Exchange with the ambient from a disc at rest, Biot number 0.5: the mean temperature
  decays at the rate of the first mode of the exact solution (``lam J1 = Bi J0``,
  ``rate = alpha lam^2 / R^2``), not at lumped cooling's ``2 Bi alpha / R^2`` (a uniform
  disc losing ``h_a`` through its rim). The two are 2.5 % apart at Bi = 0.1, where this
  test used to run with a 4 % tolerance that lumped cooling passed too; at Bi = 0.5
  (lam = 0.9408) they are 13.0 % apart (27 % at Bi = 1). Measured against the exact
  rate at 20 particles across: -2.5 % (Bi = 0.1), -0.1 % (0.5), +2.5 % (1); at 40:
  +0.4 % (0.5), +1.6 % (1). Tolerance 4 %: the discretisation error over Bi = 0.1-1 at
  20 across, and under a third of the gap lumped cooling would show. (A square is
  first order worse, -5.4 % and -2.8 % at Bi = 0.1: the colour gradient under-counts corners.)
"""

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.optimize import brentq
from scipy.special import j0, j1

import sphflow
from sphflow.analytic import periodic_temperature_step
from sphflow.engine.rheology import plateau_viscosity, thermal_parameters, viscosity_at, LAWS
from sphflow.runner import Simulation
from sphflow.spec import Material, Scenario
from sphflow.fields import fluid_mask

K_COND, CP, RHO = 1.0, 1.0, 1000.0  # diffusivity 1e-3 m2/s: a short, cheap run
ALPHA = K_COND / (RHO * CP)


def _at_rest(heat_solver: str = "auto", **fields) -> Scenario:
    base = dict(
        dim=2, gravity=[0.0, 0.0],
        material={"rho0": RHO, "rheology": {"model": "newtonian", "viscosity": 1e-3}},
        numerics={"reference_speed": 0.01, "reference_length": 0.1, "heat_solver": heat_solver},
    )
    return Scenario(**{**base, **fields})


def _fluid_frame(ds, frame=-1):
    f = fluid_mask(ds)
    return {name: ds[name].values[frame, f] for name in ("x", "y", "temperature")}


@pytest.mark.parametrize("heat_solver", ["explicit", "implicit"])
def test_temperature_step_follows_erfc(heat_solver):
    """A temperature step in a periodic column at rest against erfc: explicit conduction at its
    thermal limit (280 steps) within 0.3 K of the 100 K step (measured 0.10 K); backward Euler
    under its time-error control (116 steps, 104 of them set by it) within 0.4 K (measured 0.28 K:
    first order in time; at the sound step, 40 steps, 0.35 K)."""
    length, n = 0.1, 50
    dx = length / n
    width = 18 * dx
    t_end = 0.02 * length**2 / ALPHA  # diffusion length 2 sqrt(alpha t) = 0.28 of the period
    s = _at_rest(
        heat_solver,
        domain={"lo": [0, 0], "hi": [width, length], "periodic": [True, True]},
        fluid=[{"lo": [0, 0], "hi": [width, length / 2], "temperature": 300.0, "hydrostatic": False},
               {"lo": [0, length / 2], "hi": [width, length], "temperature": 400.0, "hydrostatic": False}],
        heat={"conductivity": K_COND, "heat_capacity": CP, "initial_temperature": 300.0},
        dx=dx, t_end=t_end,
    )
    ds = sphflow.run(s)
    fr = _fluid_frame(ds)
    exact = periodic_temperature_step(fr["y"], float(ds.time[-1]), length, ALPHA, 300.0, 400.0)
    assert np.abs(fr["temperature"] - exact).max() < (0.3 if heat_solver == "explicit" else 0.4)
    # conduction between equal masses conserves the mean temperature to round-off (the implicit
    # system's symmetric operator too, to its CG tolerance)
    assert fr["temperature"].mean() == pytest.approx(350.0, abs=1e-9 if heat_solver == "explicit" else 1e-6)
    if heat_solver == "explicit":
        assert ds.attrs["steps_limited_by_thermal"] > 0
    else:
        assert ds.attrs["steps_limited_by_thermal"] == 0 and ds.attrs["steps"] * 2 < 280
        assert ds.attrs["implicit_heat_solves"] == ds.attrs["steps"]
    assert ds.temperature.attrs["units"] == "K"


@pytest.mark.parametrize("heat_solver", ["explicit", "implicit"])
def test_steady_linear_profile_between_hot_and_cold_walls(heat_solver):
    length, n = 0.1, 20
    dx = length / n
    t = 3 * dx
    s = _at_rest(
        heat_solver,
        domain={"lo": [0, -t], "hi": [10 * dx, length + t], "periodic": [True, False]},
        fluid=[{"lo": [0, 0], "hi": [10 * dx, length], "hydrostatic": False}],
        walls=[{"lo": [0, -t], "hi": [10 * dx, 0], "temperature": 400.0},
               {"lo": [0, length], "hi": [10 * dx, length + t], "temperature": 300.0}],
        heat={"conductivity": K_COND, "heat_capacity": CP, "initial_temperature": 300.0},
        dx=dx, t_end=length**2 / ALPHA,  # the slowest mode has decayed by e^-pi^2
        output_interval=0.5 * length**2 / ALPHA,
    )
    fr = _fluid_frame(sphflow.run(s))
    exact = 400.0 - 100.0 * fr["y"] / length
    assert np.abs(fr["temperature"] - exact).max() < 0.05


@pytest.mark.parametrize("heat_solver", ["explicit", "implicit"])
def test_ambient_exchange_cools_at_the_first_mode_rate(heat_solver):
    diameter, n = 0.1, 20
    radius, dx = diameter / 2, diameter / n
    k, h_a = 500.0, 5000.0  # Biot number h R / k = 0.5
    alpha = k / (RHO * CP)
    biot = h_a * radius / k
    lam = brentq(lambda x: x * j1(x) - biot * j0(x), 1e-9, 2.0)  # first root for a cylinder
    rate = alpha * lam**2 / radius**2
    # lumped cooling (uniform disc, rim loss 2 pi R h_a dT): 13 % faster here, outside the bound
    lumped = 2.0 * biot * alpha / radius**2
    assert lumped == pytest.approx(1.1299 * rate, rel=1e-3)
    t_end = 1.0 / rate
    s = _at_rest(
        heat_solver,
        domain={"lo": [-diameter, -diameter], "hi": [2 * diameter, 2 * diameter]},
        fluid=[{"lo": [0, 0], "hi": [diameter, diameter], "shape": "ellipsoid", "hydrostatic": False}],
        heat={"conductivity": k, "heat_capacity": CP, "initial_temperature": 400.0,
              "ambient_temperature": 300.0, "ambient_exchange": h_a},
        dx=dx, t_end=t_end, output_interval=t_end / 2,
    )
    ds = sphflow.run(s)
    f = fluid_mask(ds)
    excess = ds.temperature.values[:, f].mean(axis=1) - 300.0
    t = ds.time.values
    # the decay rate between the middle and last frames, where the first mode dominates
    measured = math.log(excess[1] / excess[2]) / (t[2] - t[1])
    assert measured == pytest.approx(rate, rel=0.04)
    assert measured != pytest.approx(lumped, rel=0.04)


def test_isothermal_run_does_no_heat_work():
    s = _at_rest(
        domain={"lo": [-0.05, -0.05], "hi": [0.15, 0.15]},
        fluid=[{"lo": [0, 0], "hi": [0.1, 0.1], "hydrostatic": False}],
        dx=0.01, t_end=0.01,
    )
    sim = Simulation(s)
    sim.advance(s.t_end, 50)
    assert sim.steps > 0
    # the rates, the ghost temperatures and the state were never touched: no pass computed them
    assert not sim.state.dtemp.any() and not sim.state.temp.any() and not sim.state.tghost.any()
    assert "temperature" not in sphflow.run(s)


def test_jump_number_ramp_is_linear_and_clamped():
    material = Material(
        rheology={"model": "mendes_dutra", "n": 0.5, "J": 5.0, "tau0": 50.0, "K": 10.0},
        thermal={"model": "jump_ramp", "J_solid": 300.0, "J_liquid": 1.0, "T_solid": 310.0, "T_liquid": 340.0},
    )
    law = LAWS["mendes_dutra"].law_id
    params = np.array(material.rheology.law_parameters())
    thermal = thermal_parameters(material)
    eta_s = 50.0 / (50.0 / 10.0) ** 2  # tau0 / (tau0/K)^(1/n)
    for temp, jump in ((250.0, 300.0), (310.0, 300.0), (325.0, 150.5), (340.0, 1.0), (900.0, 1.0)):
        assert plateau_viscosity(law, params, thermal, temp) == pytest.approx((jump + 1.0) * eta_s, rel=1e-12)
    # at rest the law is its plateau; sheared, the Mendes-Dutra form with that plateau
    assert viscosity_at(law, params, thermal, 325.0, 0.0) == pytest.approx(151.5 * eta_s, rel=1e-12)
    hot = Material(rheology={"model": "mendes_dutra", "n": 0.5, "J": 1.0, "tau0": 50.0, "K": 10.0})
    assert viscosity_at(law, params, thermal, 400.0, 3.0) == pytest.approx(
        viscosity_at(law, np.array(hot.rheology.law_parameters()), thermal_parameters(hot), 0.0, 3.0), rel=1e-12)


def test_arrhenius_plateau_viscosity():
    material = Material(rheology={"model": "newtonian", "viscosity": 2.0},
                        thermal={"model": "arrhenius", "activation_temperature": 3000.0, "reference_temperature": 300.0})
    law = LAWS["newtonian"].law_id
    params = np.array([2.0])
    thermal = thermal_parameters(material)
    assert viscosity_at(law, params, thermal, 300.0, 1.0) == pytest.approx(2.0, rel=1e-12)
    assert viscosity_at(law, params, thermal, 400.0, 1.0) == pytest.approx(2.0 * math.exp(3000.0 * (1 / 400 - 1 / 300)), rel=1e-12)
    # a very cold particle is stiff but finite
    assert math.isfinite(viscosity_at(law, params, thermal, 1e-3, 1.0))


@pytest.mark.parametrize("bad, message", [
    ({"thermal": {"model": "jump_ramp", "J_solid": 1.0, "J_liquid": 5.0, "T_solid": 300.0, "T_liquid": 350.0}},
     "must not exceed J_solid"),
    ({"thermal": {"model": "jump_ramp", "J_solid": 10.0, "J_liquid": 1.0, "T_solid": 350.0, "T_liquid": 300.0}},
     "must be above T_solid"),
])
def test_bad_thermal_rheology_names_the_reason(bad, message):
    with pytest.raises(ValueError, match=message):
        Material(rheology={"model": "mendes_dutra", "n": 0.5, "J": 5.0, "tau0": 50.0, "K": 10.0}, **bad)


def test_thermal_law_needs_the_heat_model_and_a_matching_rheology():
    with pytest.raises(ValueError, match="needs the heat model"):
        _at_rest(domain={"lo": [0, 0], "hi": [1, 1]}, fluid=[{"lo": [0, 0], "hi": [0.5, 0.5]}], dx=0.05, t_end=0.1,
                 material={"rheology": {"model": "newtonian", "viscosity": 1.0},
                           "thermal": {"model": "arrhenius", "activation_temperature": 1.0, "reference_temperature": 300.0}})
    with pytest.raises(ValueError, match="jump_ramp"):
        Material(rheology={"model": "bingham", "tau0": 1.0, "plastic_viscosity": 1.0},
                 thermal={"model": "jump_ramp", "J_solid": 10.0, "J_liquid": 1.0, "T_solid": 300.0, "T_liquid": 350.0})
    with pytest.raises(ValueError, match="walls\\[0\\].temperature"):
        _at_rest(domain={"lo": [0, -1], "hi": [1, 1]}, fluid=[{"lo": [0, 0], "hi": [0.5, 0.5]}], dx=0.05, t_end=0.1,
                 walls=[{"lo": [0, -1], "hi": [1, 0], "temperature": 300.0}])


def test_unstable_thermal_factor_is_refused_with_its_bound():
    """Brookshaw's conduction operator is the Morris viscous term's with k / c_p for eta, so
    forward Euler on it is stable up to the same lattice bound (Wendland C2, h = 3 dx: 0.0767 in
    2D, 0.0727 in 3D; the default 0.02 is 0.26 of it): above it the spec refuses the run, naming
    the field and the bound; without the heat model the factor is not read."""
    from sphflow.engine.kernels import explicit_viscous_bound

    bound = explicit_viscous_bound("wendland_c2", 2, 3.0, "morris")
    assert bound == pytest.approx(0.0767, abs=1e-4)
    assert explicit_viscous_bound("wendland_c2", 3, 3.0, "morris") == pytest.approx(0.0727, abs=1e-4)
    with pytest.raises(ValidationError, match=r"numerics.thermal_dt_factor = 0.08 is above .* bound 0.0767"):
        sphflow.scenes.melting(dx=0.01, thermal_dt_factor=0.08)
    sphflow.scenes.melting(dx=0.01, thermal_dt_factor=0.076)
    sphflow.scenes.melting(dx=0.01, heat=False, thermal_dt_factor=0.08)


def test_heat_solver_auto_takes_the_implicit_step_where_heat_sets_the_step():
    """Auto: implicit conduction with an incompressible pressure solver whose Courant step the thermal
    limit would cut (the 2D melting with ISPH: 1,800 thermal-limited steps explicit, 432 implicit, the
    mean temperature within 1.1 K at every frame: docs/numerics.md); explicit with WCSPH; none
    without heat. The resolved value is what the run records."""
    from sphflow.numerics import resolve

    assert resolve(sphflow.scenes.melting(dx=0.01, pressure_solver="isph"))[0].numerics.heat_solver == "implicit"
    assert resolve(sphflow.scenes.melting(dx=0.01))[0].numerics.heat_solver == "explicit"
    assert resolve(sphflow.scenes.melting(dx=0.01, heat=False))[0].numerics.heat_solver is None
    named = sphflow.scenes.melting(dx=0.01, pressure_solver="isph", heat_solver="explicit")
    assert resolve(named)[0].numerics.heat_solver == "explicit"
