"""Round-trip tier: the trajectory file holds the documented schema and what was computed."""

import json

import netCDF4
import numpy as np
import pytest

import sphflow
from sphflow.runner import Simulation


def _tiny_tank(**kw):
    args = dict(depth=0.04, width=0.04, dx=0.004, t_end=0.02, output_interval=0.005)
    return sphflow.scenes.hydrostatic(**{**args, **kw})


def test_schema(tmp_nc):
    s = _tiny_tank()
    sphflow.run(s, output=tmp_nc)
    with netCDF4.Dataset(tmp_nc) as nc:
        assert nc.dimensions["time"].isunlimited()
        assert list(nc.dimensions)[0] == "time"
        assert nc["particle"].cf_role == "trajectory_id"
        assert nc.featureType == "trajectory"
        assert nc.Conventions.startswith("CF-")
        assert nc.sphflow_version == sphflow.__version__
        assert sphflow.Scenario.model_validate_json(nc.scenario) == s
        assert list(nc["kind"].flag_values) == [0, 1]
        assert nc["kind"].flag_meanings == "fluid wall"
        assert nc["time"].units == "s"
        for name, units in [("x", "m"), ("y", "m"), ("vx", "m s-1"), ("density", "kg m-3"), ("pressure", "Pa"),
                            ("viscosity", "Pa s"), ("shear_rate", "s-1"), ("mass", "kg m-1")]:
            assert nc[name].units == units, name
            assert nc[name].long_name
        assert nc["x"].dimensions == ("time", "particle")
        assert "z" not in nc.variables
        assert nc.status == "succeeded"
        assert nc.steps > 0 and nc.steps == sum(nc.getncattr(f"steps_limited_by_{k}") for k in ("sound", "viscous", "force"))
        assert len(nc.dimensions["time"]) == 5  # t = 0 and four frames


def test_round_trip_matches_the_state(tmp_nc):
    """Frame 0 in the file is the initial state, in particle-id order, to the last bit."""
    s = _tiny_tank()
    sim = Simulation(s)
    ds = sphflow.run(s, output=tmp_nc)
    again = sphflow.open_run(tmp_nc)
    assert again.identical(ds)
    st = sim.state
    assert np.array_equal(ds.x.values[0], st.by_id("pos")[:, 0])
    assert np.array_equal(ds.y.values[0], st.by_id("pos")[:, 1])
    assert np.array_equal(ds.density.values[0], st.by_id("rho"))
    assert np.array_equal(ds.mass.values, st.by_id("mass"))
    assert np.array_equal(ds.kind.values, st.by_id("kind"))
    assert np.allclose(ds.time.values, [0, 0.005, 0.01, 0.015, 0.02], rtol=0, atol=1e-15)


def test_per_frame_step_records(tmp_nc):
    """Over each frame interval: the smallest step the limits set and its limit, the mean step
    and the steps taken. A tank at rest is sound-limited, ``dt = cfl h / (c0 + |v|max)`` with
    |v| far below c0, so ``dt_min`` is ``cfl h / c0`` to 1 %; ``dt``, the last step, was cut
    to land on the frame time and is no measure of the run's step."""
    s = _tiny_tank(output_interval=0.004)
    ds = sphflow.run(s, output=tmp_nc)
    assert np.isnan(ds.dt_min.values[0]) and np.isnan(ds.dt_mean.values[0]) and ds.dt_min_limit.values[0] == -1
    assert ds.dt_min_limit.attrs["flag_meanings"] == "none sound viscous force thermal courant time_error"
    sound = s.numerics.cfl * ds.attrs["derived_h"] / ds.attrs["derived_sound_speed"]
    np.testing.assert_allclose(ds.dt_min.values[1:], sound, rtol=0.01)
    assert np.all(ds.dt_min_limit.values[1:] == 0) and np.all(ds.dt_limit.values[1:] == 0)
    taken = np.diff(ds.step.values)
    np.testing.assert_allclose(ds.dt_mean.values[1:] * taken, np.diff(ds.time.values), rtol=1e-12)
    # ceil(interval / dt) steps of which the last is shortened: the mean lies within a step of it
    assert np.all(ds.dt_mean.values[1:] <= ds.dt_min.values[1:] * (1 + 1e-9))
    assert np.all(ds.dt_mean.values[1:] > ds.dt_min.values[1:] * (taken - 1) / taken)
    assert np.all(ds.dt.values[1:] <= ds.dt_min.values[1:] * (1 + 1e-9))


def test_output_fields_select_variables(tmp_nc):
    ds = sphflow.run(_tiny_tank().model_copy(update={"output_fields": ["pressure"]}), output=tmp_nc)
    assert {"x", "y", "pressure"} <= set(ds.data_vars)
    assert not {"vx", "density", "viscosity", "shear_rate"} & set(ds.data_vars)


def test_float32_compressed_frames_hold_the_float64_values_rounded(tmp_path):
    """output_precision float32 and output_compression: the same run, its per-frame fields stored as the
    float64 run's values rounded to float32 (the run itself unchanged), chunked by frame, zlib with shuffle."""
    full = sphflow.run(_tiny_tank(), output=tmp_path / "f8.nc")
    small = sphflow.run(_tiny_tank(output_precision="float32", output_compression=4), output=tmp_path / "f4.nc")
    assert small.x.dtype == np.float32 and small.time.dtype == np.float64
    for name in ("x", "y", "vx", "vy", "pressure", "density"):
        assert np.array_equal(small[name].values, full[name].values.astype(np.float32)), name
    with netCDF4.Dataset(tmp_path / "f4.nc") as nc:
        filters = nc["x"].filters()
        assert filters["zlib"] and filters["shuffle"] and filters["complevel"] == 4
        assert nc["x"].chunking() == [1, nc.dimensions["particle"].size]
    assert (tmp_path / "f4.nc").stat().st_size < 0.75 * (tmp_path / "f8.nc").stat().st_size


def test_output_precision_is_checked():
    with pytest.raises(ValueError, match="output_precision"):
        _tiny_tank(output_precision="float16")
    with pytest.raises(ValueError, match="output_compression"):
        _tiny_tank(output_compression=10)


def test_failed_run_keeps_frames_and_says_why(tmp_nc):
    """Water thrown upwards out of an open tank: the run stops when it leaves the domain,
    naming the particle, the step and the limit, and the frames before stay readable."""
    s = _tiny_tank(t_end=0.5, output_interval=0.002)
    spec = json.loads(s.model_dump_json())
    spec["fluid"][0]["velocity"] = [0.0, 2.0]
    with pytest.raises(sphflow.SimulationError) as info:
        sphflow.run(sphflow.Scenario.model_validate(spec), output=tmp_nc)
    err = info.value
    assert err.limit == "domain"
    assert err.particle is not None and err.step > 0
    assert f"particle {err.particle}" in err.reason and f"step {err.step}" in err.reason
    assert "left the domain" in err.reason
    ds = sphflow.open_run(tmp_nc)
    assert ds.attrs["status"] == "failed"
    assert ds.attrs["failure_reason"] == err.reason
    assert ds.sizes["time"] >= 3
    assert np.all(np.isfinite(ds.y.values))
    assert ds.time.values[-1] < err.time


def test_blow_up_is_caught_with_its_limit(tmp_nc):
    """A sound speed far too low for the hydrostatic head: the density check fires at once."""
    s = _tiny_tank(sound_speed=0.3, t_end=0.5)
    with pytest.raises(sphflow.SimulationError, match="from rho0 \\(limit 30%\\)") as info:
        sphflow.run(s, output=tmp_nc)
    assert info.value.limit == "max_density_deviation"
    assert sphflow.open_run(tmp_nc).attrs["status"] == "failed"


def test_step_budget_is_reported(tmp_nc):
    s = _tiny_tank(max_steps=10)
    with pytest.raises(sphflow.SimulationError, match="step budget of 10 steps exhausted") as info:
        sphflow.run(s, output=tmp_nc)
    assert info.value.limit == "max_steps"
    assert sphflow.open_run(tmp_nc).attrs["steps"] == 10


def test_open_run_of_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        sphflow.open_run(tmp_path / "none.nc")


def test_both_mendes_dutra_forms_give_the_same_run():
    tau0, k, n, eta0 = 0.5, 0.2, 0.5, 20.0
    gamma_s = (tau0 / k) ** (1 / n)
    j = eta0 / tau0 * gamma_s - 1
    dimensional = {"model": "mendes_dutra", "tau0": tau0, "K": k, "n": n, "eta0": eta0}
    jump = {"model": "mendes_dutra", "J": j, "n": n, "tau0": tau0, "K": k}
    runs = [
        sphflow.run(sphflow.scenes.dam_break(column_width=0.04, dx=0.004, t_end=0.02, output_interval=0.01,
                                             rheology=r, viscous_scheme="stress_tensor"))
        for r in (dimensional, jump)
    ]
    for name in ("x", "y", "vx", "vy", "density", "viscosity"):
        a, b = runs[0][name].values, runs[1][name].values
        assert np.allclose(a, b, rtol=1e-12, atol=1e-14 * np.abs(a).max()), name


def test_progress_counts_only_frames_already_in_the_file(tmp_nc):
    """The frames a progress report counts are in the file when it is made (frames are
    written in batches, about once a second): a reader fetching them, or a restart after
    the worker is killed, finds every frame counted. Counting the pending ones too, a
    service test that killed its worker after 'frames >= 2' found an empty file under load."""
    seen = []

    def check(p):
        with netCDF4.Dataset(tmp_nc) as nc:
            seen.append((p.frames, nc.dimensions["time"].size))

    s = sphflow.scenes.poiseuille(width=1e-3, dx=1e-3 / 40, body_force=1e-4, t_end=1.0, output_interval=0.01)
    sphflow.run(s, output=tmp_nc, progress=check)
    assert all(reported <= stored for reported, stored in seen), seen
    assert max(reported for reported, _ in seen) >= 2  # a batch was written while it ran
