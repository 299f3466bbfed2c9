"""Direct library use beyond sphflow.run: the Simulation object, sweeps, overrides."""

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
