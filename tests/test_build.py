"""The engine's two compiled builds give the same flow (sphflow.build): a run on one thread steps
with the serial build, on two with the parallel one, compiled from the same source. Each particle's
rates are sums in a fixed neighbour order in both, and the only cross-row reductions are maxima, so
they differ only where LLVM optimises the two apart: round-off (the dam break here after 628 steps:
2e-14 of the largest speed; bound 1e-9 of each field's largest value). Round-off may also put a
pair at the kernel's edge, or a particle at a branch of the viscosity law, on one side in one build
and on the other in the other; every term is continuous there, so the fields move by what the term
is worth at the edge: the 3D melting was 7e-15 off for 20 steps, then 7e-10 after one such event at
step 39 and 2.4e-9 after 96 (the parallel build alone gives the same bits on one and two threads),
so its bound is 1e-6. A build that dropped or doubled a term, or raced two rows, would be off by
1e-3 or more. (The periodic box of tests/test_conservation.py checks the same without walls.)

The second tier (``-m extended``): these are the only tests that compile the parallel build, about
55 s a path on a cold cache, which the default tier leaves out (docs/compile.md, "The test run").
"""

import numba
import numpy as np
import pytest

import sphflow
from sphflow import scenes
from sphflow.overrides import with_paths

pytestmark = pytest.mark.extended

FIELDS = ("x", "y", "vx", "vy", "density", "pressure", "viscosity")


def _both(scenario: sphflow.Scenario):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("Numba has a single thread here")
    one, two = (sphflow.run(with_paths(scenario, {"numerics.threads": k})) for k in (1, 2))
    assert (one.attrs["build"], two.attrs["build"]) == ("serial", "parallel")
    assert one.attrs["steps"] == two.attrs["steps"] > 50
    return one, two


def _assert_same(one, two, fields, bound):
    """Every field within ``bound`` of its largest magnitude."""
    for v in fields:
        a, b = one[v].values, two[v].values
        scale = np.abs(a).max()
        assert np.abs(a - b).max() <= bound * scale, (v, np.abs(a - b).max() / scale)


def test_dam_break_with_walls_is_the_same_in_both_builds():
    """Walls (their Adami pressure and fitted ghost velocities), a free surface and gravity."""
    one, two = _both(scenes.dam_break(column_width=0.03, dx=0.003, t_end=0.05, output_interval=0.01))
    _assert_same(one, two, FIELDS, 1e-9)


def test_melting_with_heat_is_the_same_in_both_builds():
    """Heat (conduction, the heated floor, a temperature-dependent law) in 3D: the parallel heat
    path, which no run of the default tier takes."""
    one, two = _both(scenes.melting(dim=3, dx=0.025, t_end=0.05, output_interval=0.025))
    _assert_same(one, two, (*FIELDS, "z", "vz", "temperature"), 1e-6)


def test_implicit_wcsph_dam_break_is_the_same_in_both_builds():
    """Implicit WCSPH (its acoustic solve, the walls' normal change and their tension rule): the
    parallel path the automatic choice takes for a 2D free surface from 5,000 particles. The builds'
    round-off passes through every conjugate-gradient solve (they stopped at the same iterations:
    1,689 in 77 steps); measured 1.2e-8 of the largest pressure, 2e-9 of the largest speed, so the
    bound is 1e-6 (a dropped or raced term would be 1e-3 or more)."""
    one, two = _both(scenes.dam_break(column_width=0.03, dx=0.003, t_end=0.1, output_interval=0.02,
                                      pressure_solver="implicit_wcsph"))
    assert one.attrs["implicit_viscous_iterations"] == two.attrs["implicit_viscous_iterations"]
    _assert_same(one, two, FIELDS, 1e-6)
