"""The blow-up paths and the neighbour-list growth, triggered on purpose.

* A NaN put into one fluid particle's velocity must stop the next step with
  ``NON_FINITE`` naming that particle (the NaN reaches its position in the drift, before
  any neighbour sees it). Until this test, the check was dead code: under the engine's
  fastmath flags LLVM folded ``math.isfinite(x + y)`` to True, and a NaN position was
  reported as having left the domain.
* A fluid particle faster than the sound speed (weak compressibility broken) stops the
  run with ``SPEED_LIMIT``; through :func:`sphflow.run` a free-falling block whose speed
  ``g t`` passes a low sound speed at ``t = c / g`` is reported as a
  :class:`~sphflow.SimulationError` with the frames before it kept and ``status = failed``.
* Neighbour lists shrunk mid-run must grow and give the trajectory of ample lists:
  the lists are filled in the same cell order whatever their capacity, so the
  rates are the same sums (measured: bitwise equal; bound 1e-12 relative).
"""

import math

import numpy as np
import pytest

import sphflow
from sphflow.engine.status import NON_FINITE, REACHED_TARGET, SPEED_LIMIT
from sphflow.runner import Simulation
from sphflow.fields import FLUID, fluid_mask

from test_conservation import periodic_box


def _tank():
    return sphflow.scenes.hydrostatic(depth=0.05, width=0.05, dx=0.005, t_end=0.05)


def _fluid_row(sim, k=37):
    row = int(np.flatnonzero(sim.state.kind == FLUID)[k])
    return row, int(sim.state.pid[row])


def test_nan_velocity_stops_with_non_finite_naming_the_particle():
    sim = Simulation(_tank())
    row, pid = _fluid_row(sim)
    sim.state.vel[row, 0] = np.nan
    status, bad = sim.advance(0.05, 100)
    assert status == NON_FINITE
    assert int(sim.state.pid[bad]) == pid
    reason, limit, particle = sim.describe_failure(status, bad)
    assert limit == "non_finite" and particle == pid
    assert f"fluid particle {pid} " in reason and reason.startswith("non-finite")


def test_nan_density_is_seen_after_one_step():
    # a NaN density spreads to the neighbours within the step (pressure, pass B), so the
    # report names a particle with a non-finite state, not necessarily the first one
    sim = Simulation(_tank())
    row, _ = _fluid_row(sim)
    sim.state.rho[row] = np.nan
    status, bad = sim.advance(0.05, 100)
    assert status == NON_FINITE and sim.steps == 1
    st = sim.state
    assert not np.isfinite(np.concatenate([st.vel[bad], [st.rho[bad]], st.acc[bad]])).all()


def test_speed_above_sound_speed_stops_with_speed_limit():
    sim = Simulation(_tank())
    row, pid = _fluid_row(sim)
    c0 = sim.derived.sound_speed
    sim.state.vel[row, 0] = 2.0 * c0
    sim.evaluate(with_gradient=True)
    status, bad = sim.advance(0.05, 100)
    assert status == SPEED_LIMIT and sim.steps == 1
    reason, limit, particle = sim.describe_failure(status, bad)
    assert limit == "sound_speed" and particle == pid
    assert f"fluid particle {pid} " in reason and "above the sound speed" in reason


def _falling_block(c0=0.5, t_end=0.2):
    """A block in free fall (no walls), sound speed c0: its speed g t passes c0 at t = c0 / g."""
    return sphflow.Scenario(
        dim=2, domain={"lo": [0.0, -1.0], "hi": [0.1, 0.1]},
        fluid=[{"lo": [0.03, 0.0], "hi": [0.07, 0.04], "hydrostatic": False}],
        gravity=[0.0, -9.81], material={"rho0": 1000.0, "rheology": {"model": "newtonian", "viscosity": 1e-3}},
        numerics={"sound_speed": c0}, dx=0.005, t_end=t_end, output_interval=0.01,
    )


def test_run_reports_speed_limit_and_keeps_frames(tmp_path):
    out = tmp_path / "fall.nc"
    c0, g = 0.5, 9.81
    with pytest.raises(sphflow.SimulationError, match="above the sound speed") as info:
        sphflow.run(_falling_block(c0), output=out)
    err = info.value
    assert err.limit == "sound_speed" and err.particle is not None
    # free fall: the speed is g t to round-off, so it passes c0 within one step of c0 / g
    assert err.time == pytest.approx(c0 / g, rel=0.02)
    ds = sphflow.open_run(out)
    assert ds.attrs["status"] == "failed" and "above the sound speed" in ds.attrs["failure_reason"]
    times = ds.time.values
    assert len(times) == math.floor(c0 / g / 0.01) + 1  # t = 0, 0.01, ..., 0.05: every frame before it
    assert np.all(np.isfinite(ds.vy.values))
    f = fluid_mask(ds)
    assert np.allclose(ds.vy.values[:, f], -g * times[:, None], rtol=1e-6)


def test_run_reports_non_finite_and_keeps_frames(tmp_path, monkeypatch):
    """A NaN appearing mid-run (injected once t >= 0.02 s) is a SimulationError; the file says failed."""
    original = Simulation.advance
    injected = {}

    def advance(self, t_target, max_chunk):
        if self.t >= 0.02 and not injected:
            row, pid = _fluid_row(self, 3)
            self.state.vel[row, 1] = np.nan
            injected["pid"], injected["t"] = pid, self.t
        return original(self, t_target, max_chunk)

    monkeypatch.setattr(Simulation, "advance", advance)
    out = tmp_path / "nan.nc"
    with pytest.raises(sphflow.SimulationError, match="non-finite") as info:
        sphflow.run(_falling_block(c0=5.0, t_end=0.05), output=out)
    assert info.value.limit == "non_finite" and info.value.particle == injected["pid"]
    ds = sphflow.open_run(out)
    assert ds.attrs["status"] == "failed" and f"particle {injected['pid']} " in ds.attrs["failure_reason"]
    assert ds.time.values[-1] == pytest.approx(injected["t"]) and ds.sizes["time"] >= 3
    assert np.all(np.isfinite(ds.vy.values)) and np.all(np.isfinite(ds.y.values))


def test_neighbour_lists_grow_mid_run_with_the_same_trajectory():
    ample, shrunk = Simulation(periodic_box()), Simulation(periodic_box())
    velocities = np.random.default_rng(3).normal(0.0, 0.03, (ample.state.n, 2))
    for sim in (ample, shrunk):
        sim.state.vel[sim.state.pid, :2] = velocities  # by particle id
        sim.evaluate(with_gradient=True)
    for sim in (ample, shrunk):
        assert sim.advance(0.02, 1_000_000)[0] == REACHED_TARGET
    capacity = ample.neighbour_capacity
    shrunk._allocate_lists(4)  # far fewer than the ~28 neighbours within h = 3 dx
    for sim in (ample, shrunk):
        status, row = sim.advance(0.05, 1_000_000)
        assert status == REACHED_TARGET, sim.describe_failure(status, row)
    assert shrunk.neighbour_capacity > 4 and ample.neighbour_capacity == capacity
    assert shrunk.steps == ample.steps and shrunk.t == ample.t
    for name in ("pos", "vel", "rho"):
        a, b = ample.state.by_id(name), shrunk.state.by_id(name)
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(a).max()), name
