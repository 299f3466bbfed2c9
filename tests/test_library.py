"""Direct library use beyond sphflow.run: the Simulation object, sweeps, overrides."""

import math
import subprocess
import sys

import pytest

import sphflow
from sphflow.overrides import OverrideError, from_scene


def test_simulation_used_directly_in_a_fresh_process():
    """A fresh process that builds a Simulation before any thread-pool call used to segfault
    (its prange loops run inside serial compiled callers, which do not start the pool)."""
    code = ("import sphflow\nfrom sphflow.runner import Simulation\n"
            "sim = Simulation(sphflow.scenes.dam_break(dx=0.057 / 20))\n"
            "sim.advance(1.0, 5)\nprint(sim.steps)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "5"


def test_sweep_in_process_has_the_swept_parameters_as_dimensions(tmp_path):
    ds = sphflow.sweep("hydrostatic", {"numerics.cfl": [0.1, 0.05]},
                       overrides={"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.05}, output_dir=tmp_path)
    assert dict(ds.sizes) == {"numerics.cfl": 2}
    # the sound limit governs: half the CFL factor, twice the steps
    assert ds.steps.values[1] == pytest.approx(2 * ds.steps.values[0], rel=0.02)
    assert sorted(p.name for p in tmp_path.glob("point-*.nc")) == ["point-0.nc", "point-1.nc"]


def test_overrides_name_the_bad_key():
    with pytest.raises(OverrideError, match="not a parameter of the hydrostatic scene") as info:
        from_scene("hydrostatic", {"colour": "red"})
    assert info.value.key == "colour"
    with pytest.raises(OverrideError, match="not an index"):
        from_scene("dam_break", {"fluid.7.lo": [0, 0]})
    assert from_scene("dam_break", {"name": "mine", "numerics.cfl": 0.05}).name == "mine"


def test_progress_rates_leave_the_first_chunk_out(monkeypatch):
    """The first chunk of steps compiles (or loads) the stepper: ``warm`` records where it
    ended. The rate and the time left are unknown for RATE_SPAN seconds after it, then
    measured over the later half of the time since it (``window``: the latest sample at
    or before the midpoint), never over the compilation."""
    import sphflow.runner as runner

    seen = []
    s = sphflow.scenes.hydrostatic(depth=0.03, width=0.03, dx=0.005, t_end=0.05)
    sphflow.run(s, progress=seen.append)
    first = seen[0]
    assert first.warm == (first.wall_time, first.time, first.steps) and first.steps > 0
    assert len(seen) > 2 and all(p.warm == first.warm for p in seen)
    for p in seen:
        if p.wall_time - first.wall_time < runner.RATE_SPAN:
            assert p.seconds_left == math.inf and p.steps_per_second == 0.0
    monkeypatch.setattr(runner, "RATE_SPAN", 0.0)  # the window's rate, on this short run
    samples = [(p.wall_time, p.time, p.steps) for p in seen]
    for i, p in enumerate(seen[1:], start=1):
        start = samples.index(p.window)
        middle = 0.5 * (first.wall_time + p.wall_time)
        assert start < i and samples[start][0] <= middle and (start + 1 == i or samples[start + 1][0] > middle)
        wall, sim_time = p.wall_time - p.window[0], p.time - p.window[1]
        if wall > 0 and sim_time > 0:
            assert p.seconds_left == pytest.approx((s.t_end - p.time) * wall / sim_time, rel=1e-12)
            assert p.steps_per_second == pytest.approx((p.steps - p.window[2]) / wall, rel=1e-12)
    assert seen[-1].time == pytest.approx(s.t_end) and seen[-1].seconds_left == 0.0
