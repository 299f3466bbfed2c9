"""Conservation and determinism in a doubly periodic box: no walls, no gravity.

Every pair term of the method (pressure, Morris viscosity with any pair mean of the
viscosities, the nested divergence of ``eta (grad v)^T``, Monaghan's artificial viscosity,
with or without the kernel correction's symmetric pair factor) is antisymmetric in the pair, and
the minimum-image separation of a periodic pair is the exact negative of its partner's,
so the total momentum ``sum m v`` can change only by the round-off of summing ~30
neighbour terms per particle: ~1e-16 of ``sum m |v|`` per step, a few 1e-15 after the
hundreds of steps here (measured: below 6e-17). Bound 1e-12: far above round-off, far
below any real imbalance (a pressure term that is not antisymmetric moves it by ~1e-3).

Each particle's rates are sums in a fixed neighbour order, whatever the thread count;
the only cross-thread reductions are maxima (the time-step limits), which are exact.
So one and two threads must give the same trajectory to round-off. One thread runs the
serial build, two the parallel one (sphflow.build): the same source, compiled without and
with parallel loops, which LLVM optimises apart (round-off, not bitwise).
"""

import numba
import numpy as np
import pytest

import sphflow
from sphflow.engine.status import REACHED_TARGET
from sphflow.runner import Simulation
from sphflow.fields import FLUID

L = 0.05  # box side [m]
N = 20  # particles across: 400 in all (below the 5,000 where runs go serial, so threads are set explicitly)
RHEOLOGY = {"model": "mendes_dutra", "tau0": 0.5, "K": 0.05, "n": 0.5, "eta0": 50.0}  # yields at ~10 1/s


def periodic_box(t_end=0.1, threads=None, block_velocities=None, **extra) -> sphflow.Scenario:
    """A yield-stress fluid filling a doubly periodic box; blocks of it with their own velocities."""
    if block_velocities is None:
        fluid = [{"lo": [0.0, 0.0], "hi": [L, L], "hydrostatic": False}]
    else:
        k = int(round(np.sqrt(len(block_velocities))))
        w = L / k
        fluid = [{"lo": [i * w, j * w], "hi": [(i + 1) * w, (j + 1) * w], "hydrostatic": False,
                  "velocity": [float(v) for v in block_velocities[i * k + j]]}
                 for i in range(k) for j in range(k)]
    numerics = {"reference_speed": 0.1, "reference_length": L, "artificial_viscosity": 0.1, **extra}
    if threads is not None:
        numerics["threads"] = threads
    return sphflow.Scenario(
        dim=2, domain={"lo": [0.0, 0.0], "hi": [L, L], "periodic": [True, True]}, fluid=fluid,
        gravity=[0.0, 0.0], material={"rho0": 1000.0, "rheology": RHEOLOGY},
        numerics=numerics, dx=L / N, t_end=t_end, output_interval=t_end / 5,
    )


def _momentum(st):
    return (st.mass[:, None] * st.vel).sum(axis=0), float((st.mass * np.linalg.norm(st.vel, axis=1)).sum())


@pytest.mark.parametrize("consistency", [{}, {"kernel_correction": True, "viscosity_mean": "geometric"},
                                         {"kernel_correction": True, "viscosity_mean": "harmonic"}],
                         ids=["plain", "corrected-geometric", "corrected-harmonic"])
def test_linear_momentum_conserved_in_a_periodic_box(consistency):
    """Also with the kernel correction: its pair factor (B_i + B_j)/2 is symmetric, so the
    viscous pair terms stay antisymmetric (a one-sided B_i moved it by 4e-4 of sum m |v|)."""
    sim = Simulation(periodic_box(**consistency))
    st = sim.state
    fluid = st.kind == FLUID
    assert fluid.all()  # no walls: nothing outside the fluid takes momentum
    rng = np.random.default_rng(1)
    st.vel[fluid, :2] = rng.normal(0.0, 0.03, (fluid.sum(), 2))  # Mach 0.03 rms, nonzero net momentum
    sim.evaluate(with_gradient=True)
    p0, scale = _momentum(st)
    assert np.abs(p0).max() > 1e-3 * scale
    for k in range(1, 6):
        status, row = sim.advance(0.02 * k, 1_000_000)
        assert status == REACHED_TARGET, sim.describe_failure(status, row)
        p, _ = _momentum(st)
        assert np.abs(p - p0).max() < 1e-12 * scale, (sim.t, (p - p0) / scale)
    # the flow did something: viscous and plastic dissipation took most of the motion,
    # and the law was exercised from yielded to near its plateau
    _, now = _momentum(st)
    assert now < 0.5 * scale and sim.steps > 300
    assert st.eta.max() > 10 * st.eta.min()


@pytest.mark.extended  # the parallel build's compile: the second tier (tests/test_build.py)
def test_one_and_two_threads_give_the_same_trajectory():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("Numba has a single thread here")
    rng = np.random.default_rng(7)
    velocities = rng.uniform(-0.05, 0.05, (16, 2))  # a 4 x 4 patchwork of colliding blocks
    one = sphflow.run(periodic_box(threads=1, block_velocities=velocities))
    two = sphflow.run(periodic_box(threads=2, block_velocities=velocities))
    assert one.attrs["threads"] == 1 and two.attrs["threads"] == 2
    assert one.attrs["steps"] == two.attrs["steps"] > 100
    for v in ("x", "y", "vx", "vy", "density", "pressure", "viscosity"):
        a, b = one[v].values, two[v].values
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(a).max()), v
    # the file's frames conserve momentum as well
    m = one.mass.values
    p = np.stack([(m * one.vx.values).sum(axis=1), (m * one.vy.values).sum(axis=1)], axis=1)
    scale = (m * np.hypot(one.vx.values[0], one.vy.values[0])).sum()
    assert np.abs(p - p[0]).max() < 1e-12 * scale
