"""The incompressible pressure solver (``numerics.pressure_solver = "iisph"``, sphflow.pressure_solver).

Tolerances and why:

* Dam break against Martin & Moyce (1952), a/10: the same 20 % bound as the WCSPH test in
  test_flows.py, for the same reason (an instantaneous, nearly inviscid release runs ahead
  of the gate-released experiment while the surge forms). Measured with IISPH: mean 7.0 %,
  max 9.7 % (WCSPH at a/10: max 8 %). The solve must end every step within its average
  density-error tolerance (0.1 %), and the time step must be the flow's: on average at
  least 5x the sound-speed step 0.1 h / c0 WCSPH takes on the same scene (measured: 260
  steps, 8.2x; the sound limit alone would take about 2,100).
* Hydrostatic tank: expected to fail today (strict xfail, so that a fix shows). The
  summation density is short in the top three rows at h = 3 dx; clamped at p = 0 they fall
  and stir the tank (0.4-0.8 m/s in a 0.1 m tank, pressure gradient 35-65 % of rho0 g).
  The bounds are the WCSPH test's (test_flows.py): rms pressure error 2 % of rho0 g H.
"""

import numpy as np
import pytest

import sphflow
from sphflow.analytic import martin_moyce_front
from sphflow.validation import dam_break_front_errors, hydrostatic_error

from conftest import fluid_rows


def test_default_pressure_solver_is_wcsph():
    assert sphflow.scenes.dam_break().numerics.pressure_solver == "wcsph"


def test_dam_break_front_iisph():
    a = 0.05715
    s = sphflow.scenes.dam_break(column_width=a, dx=a / 10, output_interval=0.005, pressure_solver="iisph")
    ds = sphflow.run(s)
    rel, t_star = dam_break_front_errors(ds, a)
    assert len(rel) == len(martin_moyce_front())
    assert np.all(np.abs(rel) < 0.20), dict(zip(t_star, rel))
    # every step's solve reached the tolerance, in at least the two iterations asked for
    it = ds.pressure_iterations.values[1:]
    assert np.all(it >= 2.0)
    assert ds.density_error.values.max() <= s.numerics.pressure_tolerance
    assert ds.attrs["pressure_solves"] == ds.attrs["steps"]
    # the step is the flow's: mostly the Courant limit, far above WCSPH's sound limit
    assert ds.attrs["steps_limited_by_courant"] > 0.9 * ds.attrs["steps"]
    h, c0 = ds.attrs["derived_h"], ds.attrs["derived_sound_speed"]
    sound_dt = s.numerics.cfl * h / c0
    assert s.t_end / ds.attrs["steps"] > 5 * sound_dt


@pytest.mark.xfail(strict=True, reason="IISPH tank at rest stirs itself: summation density short in the top rows")
def test_hydrostatic_tank_iisph_with_implicit_viscosity():
    """The same damped tank as the WCSPH test (eta = 100 Pa s), here with the implicit viscous step."""
    depth = 0.1
    s = sphflow.scenes.hydrostatic(depth=depth, width=0.1, dx=0.005, t_end=0.5, output_interval=0.05,
                                   rheology={"model": "newtonian", "viscosity": 100.0}, pressure_solver="iisph",
                                   viscosity_solver="implicit")
    ds = sphflow.run(s)
    assert hydrostatic_error(ds, depth) < 0.02
    f = fluid_rows(ds)
    assert ds.max_speed.values[-1] < 0.01 * np.sqrt(2 * 9.81 * depth)
    assert f.sum() > 0
