"""Implicit WCSPH (``numerics.pressure_solver = "implicit_wcsph"``): WCSPH's equation of state
and continuity density with the pressure's change over the step solved by backward Euler inside
the implicit viscous step (sphflow.engine.implicit_viscosity, the acoustic term). Tolerances:

* The acoustic operator: the engine's matrix-free product against an independent dense
  ``dt (c0^2 dt / rho0^2) D^T M D`` built here from the pairs, to round-off (1e-12).
* The tank at rest: pressure within WCSPH's own rms error (same tank, same frames) and the
  speed below 1 % of sqrt(g H) at every frame; at its force step (15x WCSPH's sound step).
* The J = 1e3 slump at H/dx 20: height, the spread ``std(x)`` and the mean height ``mean(y)``
  within 1 % of the WCSPH run with the same implicit viscous step (measured +0.1 / -0.8 / +0.2 %),
  the half-width within 1.5 % (measured -1.2 %): the half-width is the outermost particle's, and
  1 % of it is 0.18 dx. At dt -> 0 the two runs are 0.2-0.6 % apart (the same equations); at
  the default step the error left is backward Euler's (docs/benchmarks.md).
"""

import math

import numpy as np
import pytest
from pydantic import ValidationError

import sphflow
from sphflow.numerics import resolve
from sphflow.derived import derive
from sphflow.fields import FLUID, fluid_mask
from sphflow.runner import Simulation
from sphflow.validation import dam_break_front_errors, dam_break_height_errors, hydrostatic_error

from conftest import dense_operator, stiff_slump

IMPLICIT = {"pressure_solver": "implicit_wcsph", "viscosity_solver": "implicit"}


def test_acoustic_operator_is_the_mass_weighted_grad_div():
    """``<x, B x>_M`` gains ``dt w sum_k m_k D_k(x)^2`` (``w = c0^2 dt / rho0^2``, ``k`` over fluid
    and wall rows): the product's acoustic part equals ``dt w D^T M D`` with ``D`` built here from
    the neighbour lists (WCSPH's continuity rate of the fluid rows, and of the wall rows from their
    fluid neighbours' motion along the wall's normal), so it is symmetric and positive semi-definite, and its Jacobi diagonal
    (averaged over the components) is the one whose mean over the fluid rows the preconditioner
    uses."""
    h = 0.05
    s = sphflow.scenes.hydrostatic(depth=h, width=h, dx=h / 6, t_end=0.1, **IMPLICIT)
    sim = Simulation(s)
    iv = sim.build.module("implicit_viscosity")  # the build the run steps with
    st, nb, vs, phys = sim.state, sim.neighbours, sim.viscous_solver, sim.physics
    fluid = np.flatnonzero(st.kind == FLUID)
    dt = 1e-3
    weight = phys.c0**2 * dt / phys.rho0**2
    vs.theta_step[0] = 1.0

    def dense(w):
        vs.acoustic[0] = w
        iv._pair_coefficients(st, sim.grid, nb, phys, vs)
        return dense_operator(sim, dt)

    viscous = dense(0.0)
    both = dense(weight)
    row = {f: k for k, f in enumerate(fluid)}
    walls = np.flatnonzero(st.kind != FLUID)
    wall_row = {w: len(fluid) + k for k, w in enumerate(walls)}
    d = np.zeros((st.n, 2 * len(fluid)))
    for i in fluid:
        for k in range(nb.nbr_n[i]):
            j = nb.nbr[i, k]
            g = st.mass[j] * nb.nbr_f[i, k] * (st.pos[i, :2] - st.pos[j, :2])  # m_j grad_i W_ij
            d[row[i], 2 * row[i]:2 * row[i] + 2] += g
            if st.kind[j] == FLUID:
                d[row[i], 2 * row[j]:2 * row[j] + 2] -= g
            else:  # the wall's own rate along its normal, D_w = sum_i m_i ((x_i - x_w) . n) (n . grad_i W_iw)
                n = st.to_surface[j, :2] / np.linalg.norm(st.to_surface[j])
                d[wall_row[j], 2 * row[i]:2 * row[i] + 2] += st.mass[i] / st.mass[j] * (g @ n) * n
    assert np.abs(d[len(fluid):]).max() > 0.0  # the walls take part
    masses = np.concatenate([st.mass[fluid], st.mass[walls]])
    expected = dt * weight * d.T @ np.diag(masses) @ d
    assert np.abs((both - viscous) - expected).max() < 1e-12 * np.abs(expected).max()
    assert np.abs(both - both.T).max() < 1e-12 * np.abs(both).max()
    assert np.linalg.eigvalsh(both)[0] > 0.0
    diagonal = np.diag(expected).reshape(-1, 2) / st.mass[fluid][:, None] / (dt * weight)
    assert np.allclose(vs.acoustic_diag[fluid], diagonal.mean(axis=1), rtol=1e-12)
    assert np.isclose(vs.acoustic[1], diagonal.mean(), rtol=1e-12)  # the preconditioner's shift


def test_tank_at_rest_as_accurate_as_wcsph_at_a_force_step():
    h = 0.05

    def tank(**numerics):
        s = sphflow.scenes.hydrostatic(depth=h, width=h, dx=h / 10, t_end=0.3, output_interval=0.05, **numerics)
        return sphflow.run(s)

    implicit = tank(**IMPLICIT)
    explicit = tank()
    assert hydrostatic_error(implicit, h) <= hydrostatic_error(explicit, h)
    assert float(implicit.max_speed.max()) < 0.01 * math.sqrt(9.81 * h)
    # under the default time-error control (1e-4 for implicit WCSPH): 68 steps against WCSPH's 1,986
    # (66 without the control; 156 at 1e-5, the same pressure error)
    assert implicit.attrs["steps"] * 15 < explicit.attrs["steps"]
    # the pressure is WCSPH's equation of state of the density the step carries
    f = fluid_mask(implicit)
    c0 = derive(implicit.sph.scenario).sound_speed
    rho, p = implicit.density.values[-1, f], implicit.pressure.values[-1, f]
    assert np.allclose(p, c0**2 * (rho - 1000.0), rtol=1e-9, atol=1e-9 * 1000.0 * 9.81 * h)
    assert implicit.attrs["pressure_solves"] == implicit.attrs["steps"]


def test_stiff_slump_deposit_near_the_wcsph_run():
    """Mendes-Dutra J = 1e3 (tests/conftest.py's column) at H/dx 20, t = 0.6 s, both with the
    implicit viscous step. Under the default time-error control (1e-4) implicit WCSPH took 205 steps
    against WCSPH's 2,869, half-width -0.74 % (without the control 64 steps and -1.21 %; at 1e-5
    1,009 and -0.53 %)."""
    h = 0.1
    gamma = math.sqrt(9.81 / h)
    tau0 = 0.1 * 1000.0 * 9.81 * h
    law = {"model": "mendes_dutra", "J": 1e3, "n": 0.5, "shear_rate_scale": gamma, "viscosity_scale": tau0 / gamma}

    def deposit(**numerics):
        s = sphflow.scenes.slump(column_width=h, column_height=h, dx=h / 20, rheology=law, t_end=0.6,
                                 output_interval=0.1, viscosity_solver="implicit", **numerics)
        ds = sphflow.run(s)
        f = fluid_mask(ds)
        x, y = ds.x.values[-1, f], ds.y.values[-1, f]
        return np.array([y.max(), 0.5 * (x.max() - x.min()), x.std(), y.mean()]), ds.attrs["steps"]

    implicit, steps = deposit(pressure_solver="implicit_wcsph")
    wcsph, steps_w = deposit()
    off = implicit / wcsph - 1
    assert np.all(np.abs(off[[0, 2, 3]]) < 0.01), off
    assert abs(off[1]) < 0.015, off
    assert steps * 10 < steps_w


def test_spec_refuses_implicit_wcsph_without_the_implicit_viscous_step():
    with pytest.raises(ValidationError, match=r"numerics.pressure_solver = 'implicit_wcsph' .* viscosity_solver = "
                                              r"'implicit' or 'auto' \(got 'explicit'\)"):
        sphflow.scenes.hydrostatic(pressure_solver="implicit_wcsph", viscosity_solver="explicit")
    with pytest.raises(ValidationError, match=r"implicit_time_scheme = 'tr_bdf2' does not apply"):
        sphflow.scenes.hydrostatic(implicit_time_scheme="tr_bdf2", **IMPLICIT)
    assert Simulation(sphflow.scenes.hydrostatic(**IMPLICIT)).viscous_solver.tr_bdf2 is False


def _trajectory(s):
    """The positions and velocities a run ends with, and the steps each limit governed."""
    ds = sphflow.run(s)
    a = ds.attrs
    limits = {name: a[f"steps_limited_by_{name}"] for name in ("thermal", "force", "courant")}
    return np.concatenate([ds.x.values[-1], ds.y.values[-1], ds.vx.values[-1], ds.vy.values[-1]]), limits


# "thermal" compiles implicit WCSPH with implicit heat, a path of its own: in the second tier
@pytest.mark.parametrize("case", [pytest.param("thermal", marks=pytest.mark.extended), "flow"])
def test_default_picard_iterates_only_at_the_steps_the_flow_sets(case):
    """The Picard loop of implicit WCSPH with a shear-dependent law (2 solves a step by default):
    one solve a step where the heat model's thermal limit sets a step far below the flow's (the
    2D melting), the same run to the bit as ``picard_iterations = 1``; two where the force limit
    sets it (a J = 1e3 slump), the same as ``picard_iterations = 2`` and unlike 1, so the rule
    decides something."""
    if case == "thermal":
        def scene(**kw):
            return sphflow.scenes.melting(dx=0.01, t_end=0.01, output_interval=None, **IMPLICIT, **kw)
        governing, expected, other = "thermal", 1, None
    else:
        # without the time-error control, whose steps are far below the flow's here (one solve each)
        def scene(**kw):
            return stiff_slump(1e3, t_end=0.05, output_interval=None, implicit_time_tolerance=1.0, **IMPLICIT, **kw)
        governing, expected, other = "force", 2, 1
    assert resolve(scene())[0].numerics.picard_iterations == 2
    default, limits = _trajectory(scene())
    assert limits[governing] == sum(limits.values()), limits
    same, _ = _trajectory(scene(picard_iterations=expected))
    assert np.array_equal(default, same)
    if other is not None:
        different, _ = _trajectory(scene(picard_iterations=other))
        assert not np.array_equal(default, different)


@pytest.mark.parametrize("viscosity", [1e-3, 100.0])
def test_morris_term_explicit_only_where_the_step_is_far_from_stiff(viscosity):
    """Water at a flow-set step (``x = dt lam`` about 1e-5) takes the Morris term explicitly
    (theta = 0): the solve's operator is then the acoustic term alone, ``B - I`` with the acoustic
    weight at 0 is zero. At eta = 100 Pa s (``x`` well above ``EXPLICIT_STIFFNESS``) theta stays
    the scheme's and the Morris term is in the operator."""
    h = 0.05
    s = sphflow.scenes.hydrostatic(depth=h, width=h, dx=h / 6, t_end=0.1,
                                   rheology={"model": "newtonian", "viscosity": viscosity}, **IMPLICIT)
    sim = Simulation(s)
    iv = sim.build.module("implicit_viscosity")  # the build the run steps with
    sim.advance(1.0, 1)
    vs = sim.viscous_solver
    theta = vs.theta_step[0]
    vs.acoustic[0] = 0.0
    iv._pair_coefficients(sim.state, sim.grid, sim.neighbours, sim.physics, vs)
    viscous = dense_operator(sim, float(sim.log.dt[0]))
    if viscosity < 1.0:
        assert theta == 0.0
        assert np.abs(viscous).max() == 0.0
    else:
        assert theta >= 0.5
        assert np.abs(viscous).max() > 0.0


def test_dam_break_column_falls_along_the_back_wall():
    """The dam-break notebook's checks (examples/dam_break.ipynb) with implicit WCSPH: the front and
    the column height at the back wall within 20 % of Martin & Moyce at every tabulated time (the
    scene at a/20; WCSPH 13.1 / 15.4 %). Before a wall's own pressure change took only the motion
    along its normal, the walls below a particle sliding down the back wall rose in pressure until it
    stopped, and the column's top stayed there: 158 % at tau = 3.06. No mechanical energy gained."""
    a = 0.05715
    scenario = sphflow.scenes.dam_break(column_width=a, output_interval=0.01, pressure_solver="implicit_wcsph")
    ds = sphflow.run(scenario)
    front, _ = dam_break_front_errors(ds, a)
    height_error, _ = dam_break_height_errors(ds, a, scenario.dx)
    assert np.abs(front).max() < 0.20
    assert np.abs(height_error).max() < 0.20
    e = ds.sph.energy().mechanical.values
    assert np.all(e <= e[0] * 1.002)
