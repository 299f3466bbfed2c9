"""Smoke tier: every scene builds, in 2D and 3D, and runs a few steps without failing.

On one thread, so on the serial build: the 3D scenes' 5,000-plus particles would otherwise take
the parallel build, whose compile (about 55 s) is checked in the second tier (tests/test_build.py)."""

import numpy as np
import pytest

import sphflow
from sphflow.scenes import SCENES

SMALL = {
    "hydrostatic": dict(depth=0.03, width=0.03, dx=0.005),
    "poiseuille": dict(width=1e-3, dx=1e-4),
    "couette": dict(width=1e-3, dx=1e-4),
    "dam_break": dict(column_width=0.03, dx=0.005),
    "slump": dict(column_width=0.03, column_height=0.03, dx=0.005),
    "melting": dict(size=0.03, dx=0.005),
    "debris_flow": dict(mass_length=0.04, mass_height=0.03, slope_length=0.1, floor_length=0.1, dx=0.005),
}


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_runs_a_few_steps(name, dim):
    t_end = 1e-4 if name in ("poiseuille", "couette") else 2e-3
    s = SCENES[name](dim=dim, t_end=t_end, threads=1, **SMALL[name])
    ds = sphflow.run(s)
    assert ds.attrs["status"] == "succeeded"
    assert ds.attrs["steps"] >= 1
    for c in ("x", "y", "z")[:dim]:
        assert np.all(np.isfinite(ds[c].values))
    assert ("z" in ds) == (dim == 3)
    if name in ("hydrostatic", "dam_break", "slump", "melting", "debris_flow"):  # gravity along -y in 2D, -z in 3D
        g = s.body_force()
        assert g[dim - 1] < 0 and np.count_nonzero(g) == 1


@pytest.mark.parametrize("name", sorted(SCENES))
def test_default_scene_is_a_valid_spec(name):
    s = SCENES[name]()
    assert sphflow.Scenario.model_validate_json(s.model_dump_json()) == s
