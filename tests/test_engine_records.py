"""The engine's state records: one compiled signature per entry point, and the vorticity
output field (added through the field registry)."""

import subprocess
import sys

import numpy as np

import sphflow
from sphflow.runner import Simulation


def test_one_compiled_signature_per_entry_point_in_2d_3d_heat_and_periodic():
    """Every scenario type shares one signature per compiled entry point: a scalar or
    array of another type in a record (an int where a float belongs, a read-only or
    non-contiguous array, a constant typed as a literal) would compile a second copy, and its
    compile time, unseen. The stepper has two, by design: the heat record's type (NoHeat or
    HeatModel) keeps the heat step out of isothermal runs. ``evaluate_rates`` is inlined into
    the step bodies and run from its Python source at a run's start: it is never compiled on its
    own. A fresh process, so only what this test runs is counted."""
    code = """
import sys
import sphflow
from sphflow.runner import Simulation
scenes = [
    sphflow.scenes.dam_break(dx=0.057 / 10),
    sphflow.scenes.poiseuille(width=1e-3, dx=1e-4, body_force=1e-4, t_end=1.0),
    sphflow.scenes.hydrostatic(depth=0.02, width=0.02, dx=0.004, dim=3),
    sphflow.scenes.melting(dx=0.01),
]
for s in scenes:
    sim = Simulation(s)
    sim.advance(1.0, 3)
assert sim.build.name == "serial"  # small runs: one thread, the serial build (sphflow.build)
forces = sys.modules[sim.build.stepper.__package__ + ".forces"]
print([len(f.signatures) for f in (sim.build.step_until, sim.build.evaluate_rates, sim.build.sort_by_cell,
                                    forces.density_rate_and_gradient, forces.accelerations, forces.heat_rates)])
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split("\n")[-2] == "[2, 0, 1, 1, 1, 1]"


def _rotating(dim: int) -> Simulation:
    """A fluid block at rest, given a rigid rotation about the vertical axis by hand."""
    lo, hi = [0.0] * dim, [0.02] * dim
    s = sphflow.Scenario(
        dim=dim, dx=0.001, t_end=1.0, gravity=[0.0] * dim,
        domain={"lo": [-0.01] * dim, "hi": [0.03] * dim},
        material={"rheology": {"model": "newtonian", "viscosity": 1e-3}},
        fluid=[{"lo": lo, "hi": hi, "hydrostatic": False}],
        numerics={"reference_speed": 0.01, "threads": 1},  # 8,000 particles in 3D: the serial build all the same
    )
    sim = Simulation(s)
    st = sim.state
    omega = 3.0
    st.vel[:, 0] = -omega * (st.pos[:, 1] - 0.01)
    st.vel[:, 1] = omega * (st.pos[:, 0] - 0.01)
    sim.evaluate(with_gradient=True)
    return sim


def test_vorticity_of_a_rigid_rotation_is_twice_the_rate():
    """curl v = 2 omega for v = omega x r. Interior particles (full kernel support) see
    the SPH gradient of a linear field, exact up to the lattice moment of the kernel
    (0.26 % for Wendland C2 at h = 3 dx): 1 % bound. In 3D the output is |curl v|."""
    for dim in (2, 3):
        sim = _rotating(dim)
        st = sim.state
        inner = np.all(np.abs(st.pos[:, :dim] - 0.01) < 0.01 - sim.derived.h, axis=1)
        assert inner.sum() > 10
        np.testing.assert_allclose(st.vorticity[inner], 6.0, rtol=0.01)
        # rotation does not deform: |D| is zero to the same accuracy
        assert np.abs(st.shear_rate[inner]).max() < 0.01 * 6.0


def test_vorticity_is_written_to_the_trajectory(tmp_nc):
    ds = sphflow.run(sphflow.scenes.dam_break(dx=0.057 / 10, t_end=0.02), output=tmp_nc)
    assert ds.vorticity.attrs["units"] == "s-1"
    assert np.isfinite(ds.vorticity.values).all() and np.abs(ds.vorticity.values[-1]).max() > 0
