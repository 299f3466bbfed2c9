"""A small subset of the stability sweep (benchmarks/stability_sweep.py) in the default run.

From a runny liquid (J = 0) to a nearly rigid solid (J = 1e4) on a coarse slump: no NaN,
the fluid mass kept in every frame (every fluid particle finite and inside the domain,
so the mass of those is the initial mass to round-off), density within 3 % of rho0 (the
weakly compressible target is 1 %, the sweep measured at most 1.3 %), the fluid volume
``sum(m / rho)`` within 1 % of its initial value in every frame (the mean compression
of a column under its own weight is ``g H / (2 c^2)``, half the 1 % target at Mach 0.1;
measured at most 0.20 %), and a point that cannot finish within its step budget says so
with the step count and the time reached. The sweep's points take the explicit viscous step
(named: the automatic choice takes the implicit one for the stiff points, tested in
test_implicit_viscosity.py).
"""

import math

import numpy as np
import pytest

import sphflow
from sphflow.fields import fluid_mask

H = 0.1
G = 9.81


def _slump(j, n, budget):
    gamma_s = math.sqrt(G / H)
    tau0 = 0.1 * 1000.0 * G * H
    rheology = {"model": "mendes_dutra", "J": j, "n": n, "shear_rate_scale": gamma_s, "viscosity_scale": tau0 / gamma_s}
    return sphflow.scenes.slump(column_width=H, column_height=H, dx=H / 8, rheology=rheology, t_end=0.4,
                                output_interval=0.02, max_steps=budget, viscosity_solver="explicit")


def _sound(ds):
    f = fluid_mask(ds)
    for v in ("x", "y", "vx", "vy", "density", "viscosity", "shear_rate"):
        assert np.all(np.isfinite(ds[v].values)), v
    domain = sphflow.Scenario.model_validate_json(ds.attrs["scenario"]).domain
    lo, hi = np.array(domain.lo), np.array(domain.hi)
    pos = np.stack([ds.x.values, ds.y.values], axis=-1)
    # fluid particles present in each frame: finite state inside the domain
    present = f & np.all((pos >= lo) & (pos <= hi), axis=-1)
    present &= np.all(np.isfinite(np.stack([ds[v].values for v in ("vx", "vy", "density")], -1)), axis=-1)
    m = ds.mass.values
    mass = (m * present).sum(axis=1)
    assert np.all(present.sum(axis=1) == f.sum()), present.sum(axis=1)
    assert np.allclose(mass, m[f].sum(), rtol=1e-12, atol=0.0), mass
    assert np.abs(ds.density.values[:, f] / 1000.0 - 1).max() < 0.03
    volume = (m[f] / ds.density.values[:, f]).sum(axis=1)
    assert np.abs(volume / volume[0] - 1).max() < 0.01, volume / volume[0] - 1


@pytest.mark.parametrize("j,n", [(0.0, 0.5), (100.0, 0.2), (100.0, 1.0)])
def test_liquid_to_stiff_runs_clean(j, n):
    ds = sphflow.run(_slump(j, n, budget=200_000))
    _sound(ds)
    assert ds.attrs["status"] == "succeeded"
    # the stiffer the material, the more steps the viscous limit takes
    assert ds.attrs["steps_limited_by_viscous"] > 0 or j == 0.0


def test_nearly_rigid_point_reports_its_budget(tmp_path):
    out = tmp_path / "rigid.nc"
    with pytest.raises(sphflow.SimulationError, match="step budget of 3000 steps exhausted") as info:
        sphflow.run(_slump(1e4, 0.5, budget=3000), output=out)
    assert info.value.limit == "max_steps" and info.value.time < 0.4
    ds = sphflow.open_run(out)
    _sound(ds)
    assert ds.attrs["status"] == "failed" and ds.attrs["steps"] == 3000
    # the last frame is where the budget ran out, so the point reports how far it got
    assert float(ds.time[-1]) == pytest.approx(info.value.time)
    assert ds.attrs["smallest_dt_limit"] == "viscous"
