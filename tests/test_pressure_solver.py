"""The incompressible pressure solver (``numerics.pressure_solver = "isph"``,
sphflow.engine.pressure_solver). Each test's docstring states its
tolerance and why; in short:

* ISPH dam break against Martin & Moyce (1952), a/10: the same 20 % bound as the WCSPH test
  in test_flows.py, for the same reason (an instantaneous, nearly inviscid release runs ahead
  of the gate-released experiment while the surge forms); every solve within its tolerance and
  the step the flow's (at least 5x WCSPH's sound step).
* ISPH tanks at rest (2D water and damped, 3D; the small tank for 2 s): exact to round-off, so
  bounds 1e6 times it (the 2 s tank's speed 700 times).
* ISPH channels: the start-up series at every frame within 10 % of WCSPH's error + 2e-5.
* ISPH with the implicit viscous step on a cold J_solid = 1e4 object: under 1 % height loss
  in 0.5 s (issue 12's solid that stays solid), creeping at 1 / eta0.
"""

import numpy as np
import pytest

import sphflow
from sphflow.analytic import martin_moyce_front
from sphflow.validation import (couette_error, dam_break_front_errors, dam_break_height_errors, hydrostatic_error,
                                poiseuille_error)

from conftest import fluid_rows, stiff_slump


def test_automatic_pressure_solver():
    """Implicit WCSPH for a 2D free-surface flow of constant viscosity without heat from 5,000
    particles (a large dam break or tank); WCSPH for the small built-in scenes, 3D, confined flows,
    a yield-stress law, heat, or where the explicit viscous step is asked for (docs/numerics.md).
    The reason is recorded."""
    from sphflow.numerics import resolve

    assert sphflow.scenes.dam_break().numerics.pressure_solver == "auto"
    for scene in (sphflow.scenes.dam_break(), sphflow.scenes.hydrostatic(), sphflow.scenes.poiseuille(),
                  sphflow.scenes.slump(), sphflow.scenes.dam_break(dim=3)):
        assert resolve(scene)[0].numerics.pressure_solver == "wcsph", scene.name
    large = {"column_width": 1.5, "column_height": 1.5, "tank_length": 4.0, "dx": 0.02}
    resolved, choice = resolve(sphflow.scenes.dam_break(**large))
    assert resolved.numerics.pressure_solver == "implicit_wcsph"
    assert resolved.numerics.viscosity_solver == "implicit"
    assert resolved.numerics.implicit_time_tolerance == 1.0  # constant viscosity: no time-error control
    assert "7,143 particles" in choice.pressure_reason
    assert resolve(sphflow.scenes.hydrostatic(depth=0.2, width=0.4, dx=0.002))[0].numerics.pressure_solver \
        == "implicit_wcsph"
    for other, why in ((sphflow.scenes.dam_break(**large, viscosity_solver="explicit"), "explicit viscous"),
                       (sphflow.scenes.dam_break(**large, viscous_scheme="stress_tensor"), "explicit viscous"),
                       (sphflow.scenes.dam_break(**large, dim=3, depth=0.2), "3D"),
                       (sphflow.scenes.poiseuille(dx=0.0005), "no free surface"),
                       (sphflow.scenes.slump(dx=0.002), "shear- or temperature-dependent")):
        resolved, choice = resolve(other)
        assert resolved.numerics.pressure_solver == "wcsph" and why in choice.pressure_reason, other.name


def test_dam_break_front_isph():
    a = 0.05715
    s = sphflow.scenes.dam_break(column_width=a, dx=a / 10, output_interval=0.005, pressure_solver="isph")
    ds = sphflow.run(s)
    rel, t_star = dam_break_front_errors(ds, a)
    assert len(rel) == len(martin_moyce_front())
    assert np.all(np.abs(rel) < 0.20), dict(zip(t_star, rel))
    # every step's solve reached the tolerance (the warm start may already meet it)
    assert ds.density_error.values.max() <= s.numerics.pressure.tolerance
    assert ds.attrs["pressure_solves"] == ds.attrs["steps"]
    # the projection does no work where the kernel is complete (the sum-form gradient there): a dam
    # break only loses mechanical energy, as WCSPH's (test_accessor::test_energy, the same bound);
    # measured at most +0.00 %; +4.7 % with the corrected difference form everywhere (the surge)
    mechanical = ds.sph.energy().mechanical.values
    assert np.all(mechanical <= mechanical[0] * (1 + 2e-3)), mechanical.max() / mechanical[0] - 1
    # the step is the flow's (the Courant limit, or the force limit on the total acceleration
    # where the pressure stops a wall impact: measured 195 and 31 of 226 steps), never the sound
    # speed's, and on average far above WCSPH's sound limit
    assert ds.attrs["steps_limited_by_sound"] == 0
    assert ds.attrs["steps_limited_by_courant"] > 0.75 * ds.attrs["steps"]
    h, c0 = ds.attrs["derived_h"], ds.attrs["derived_sound_speed"]
    sound_dt = s.numerics.cfl * h / c0
    assert s.t_end / ds.attrs["steps"] > 5 * sound_dt


def _kernel_sums(pos, mass, h, kernel):
    """Every particle's summation density ``m_i W(0) + sum_j m_j W_ij`` (2D ``pos``), by a k-d tree:
    the engine's own sum recomputed outside it."""
    from scipy.spatial import cKDTree

    from sphflow.engine.kernels import kernel_value

    pairs = cKDTree(pos).query_pairs(h, output_type="ndarray")
    w = kernel_value(kernel, 2, np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1), h)
    rho = mass * kernel_value(kernel, 2, np.zeros(1), h)[0]
    np.add.at(rho, pairs[:, 0], mass[pairs[:, 1]] * w)
    np.add.at(rho, pairs[:, 1], mass[pairs[:, 0]] * w)
    return rho


def test_isph_dam_break_keeps_its_volume_and_its_column():
    """The dam_break scene (a/20, the dam-break notebook's run) with ISPH. The projection takes the
    density error out in both signs off the free surface: at the scene's end (t = 0.243 s) 68 % of
    the fluid has its kernel sum within 3 % of the start's lattice (WCSPH: 84 % at 0.24 s), where
    with the excess alone the fluid expanded and 33 % did; bound 60 %. The column at the back wall, as the
    notebook measures it, within the notebook's 20 % of Martin & Moyce: measured 10.1 % at most
    (WCSPH 15.4 %); 27-31 % at the last point with the excess alone (docs/stability.md)."""
    a = 0.05715
    s = sphflow.scenes.dam_break(column_width=a, output_interval=0.01, pressure_solver="isph")
    ds = sphflow.run(s)
    f = fluid_rows(ds)
    h = ds.attrs["derived_h"]
    ones = np.ones(ds.sizes["particle"])  # one lattice: fluid and wall particles have the same mass

    def sums(k):
        return _kernel_sums(np.c_[ds.x.values[k], ds.y.values[k]], ones, h, s.numerics.kernel)[f]

    lattice = np.median(sums(0))
    share = np.mean(np.abs(sums(-1) / lattice - 1.0) < 0.03)
    assert share > 0.60, share
    err, _ = dam_break_height_errors(ds, a, s.dx)
    assert np.abs(err).max() < 0.20, np.round(100 * err, 1)


# eta = 100 Pa s takes ISPH with the implicit viscous step, a path of its own: the second tier
@pytest.mark.parametrize("viscosity", [1e-3, pytest.param(100.0, marks=pytest.mark.extended)])
def test_hydrostatic_tank_isph_stays_at_rest(viscosity):
    """The hydrostatic pressure is the discrete solution of the projection (walls' mirror, the
    free surface half a spacing out, the first-moment term), so a tank at rest stays at rest
    to round-off: measured rms pressure error ~1e-16 rho0 g H, largest speed 2e-11 m/s, drift
    1e-10 dx (water) and 1e-13 m/s, 1e-12 dx (eta = 100 Pa s, implicit viscous step); WCSPH:
    1.2 % / 4.5e-3 m/s / 0.09 dx and 0.65 % / 3.7e-5 m/s / 0.004 dx. The bounds are 1e6 times
    round-off, far below WCSPH's."""
    depth, dx = 0.1, 0.005
    numerics = {"viscosity_solver": "implicit"} if viscosity > 1.0 else {}
    s = sphflow.scenes.hydrostatic(depth=depth, width=0.1, dx=dx, t_end=0.5, output_interval=0.05,
                                   rheology={"model": "newtonian", "viscosity": viscosity}, pressure_solver="isph",
                                   **numerics)
    ds = sphflow.run(s)
    assert hydrostatic_error(ds, depth) < 1e-8
    assert ds.max_speed.values.max() < 1e-6
    f = fluid_rows(ds)
    drift = np.hypot(ds.x.values[-1, f] - ds.x.values[0, f], ds.y.values[-1, f] - ds.y.values[0, f])
    assert drift.max() < 1e-6 * dx


def test_isph_tank_stays_at_rest_for_seconds():
    """The service tests' 10 x 10 tank (0.02 m, dx = 0.002) to 2 s, 20 times its 0.1 s
    frames: before the warm start was carried with the drift (advect_pressure), a mode grew
    from round-off 10-70x every 0.1 s and a particle left the domain at t = 1.57 s; now the
    largest speed is at most 1.5e-12 m/s throughout (benchmarks/results/long_runs.md). The
    bound, 1e-9 m/s, is about 700 times that and 1e6 times below WCSPH's acoustic 2-11 mm/s."""
    depth = 0.02
    s = sphflow.scenes.hydrostatic(depth=depth, width=0.02, dx=0.002, t_end=2.0, output_interval=0.1,
                                   pressure_solver="isph")
    ds = sphflow.run(s)
    assert float(ds.time.values[-1]) == pytest.approx(2.0)
    assert ds.max_speed.values.max() < 1e-9
    assert hydrostatic_error(ds, depth) < 1e-8


def test_hydrostatic_tank_isph_3d_stays_at_rest():
    depth, dx = 0.05, 0.01
    s = sphflow.scenes.hydrostatic(dim=3, depth=depth, width=0.05, dx=dx, t_end=0.2, output_interval=0.05,
                                   pressure_solver="isph")
    ds = sphflow.run(s)
    assert hydrostatic_error(ds, depth) < 1e-8
    assert ds.max_speed.values.max() < 1e-6


@pytest.mark.parametrize("flow", ["poiseuille", "couette"])
def test_channel_start_up_isph_as_wcsph(flow):
    """Periodic channels (no free surface: the artificial compressibility keeps the system
    definite; the walls' mirror does not take the body force along the periodic axis): the
    start-up series at every frame as WCSPH's, within 10 % of its error plus 2e-5. Measured at
    10 across: Poiseuille 7.7e-6 at 1 s against WCSPH's 4.8e-6, 7.66e-3 against 7.50e-3 at the
    second frame; Couette 3.6e-6 against 3.8e-6. (With the whole body force in the mirror,
    Poiseuille was 1.5 % off.)"""
    width = 1e-3
    scene = getattr(sphflow.scenes, flow)
    error = poiseuille_error if flow == "poiseuille" else couette_error
    args = (width, 1e-4, 1e-6) if flow == "poiseuille" else (width, 1.25e-5, 1e-6)
    ref = sphflow.run(scene(dx=width / 10))
    ds = sphflow.run(scene(dx=width / 10, pressure_solver="isph"))
    assert ds.sizes["time"] == ref.sizes["time"]
    for k in range(1, ds.sizes["time"]):
        e, e_ref = error(ds, *args, frame=k), error(ref, *args, frame=k)
        assert abs(e - e_ref) <= 0.1 * e_ref + 2e-5, (k, e, e_ref)
    assert ds.attrs["steps_limited_by_sound"] == 0


def _top(ds):
    f = fluid_rows(ds)
    return ds.y.values[:, f].max(axis=1)


@pytest.mark.extended  # ISPH with the implicit viscous step: a path no default test takes
def test_cold_solid_isph_only_creeps_at_its_plateau_viscosity():
    """Issue 12's solid that stays solid: the melting scene's object without heat at
    J_solid = 1e4 (plateau viscosity 1e4 Pa s, below its yield stress everywhere) with both
    implicit solvers loses under 1 % of its height in 0.5 s (measured 0.97 %, 0.76 % before the
    pressure was solved at short steps; WCSPH with the implicit viscous step 1.59 %, Mach 0.05
    1.27 %: its acoustic compression). What it loses
    after the first frames is Stokes creep, so its rate falls as 1 / eta0: ten times the
    plateau viscosity creeps about ten times slower (measured 10.2x; the bound 5x-20x leaves
    room for the top particle's 0.006 dx resolution of the slower run)."""
    loss = {}
    for j in (1e4, 1e5):
        s = sphflow.scenes.melting(dx=0.01, t_end=0.5, heat=False, J_solid=j, viscosity_solver="implicit",
                                   pressure_solver="isph")
        ds = sphflow.run(s)
        assert ds.attrs["status"] == "succeeded" and ds.attrs["steps_limited_by_sound"] == 0
        top = _top(ds)
        loss[j] = 1.0 - top / top[0]
    assert loss[1e4][-1] < 0.01, loss[1e4]
    k = len(loss[1e4]) // 8  # from 1/8 of the run: the first frames settle the surface (0.15-0.2 %)
    creep = {j: v[-1] - v[k] for j, v in loss.items()}
    assert creep[1e5] > 0.0 and 5.0 < creep[1e4] / creep[1e5] < 20.0, creep


@pytest.mark.extended  # ISPH with the implicit viscous step: a path no default test takes
def test_isph_pressure_follows_a_viscous_column_at_short_steps():
    """A stiff viscoplastic column (issue 14's J = 1e3 Mendes-Dutra slump, H/dx = 10) released
    at a twelfth of its default force step (force_dt_factor 0.01): its sides are free, so the
    viscous normal stress takes up part of the weight and the pressure at the floor falls well
    below hydrostatic within 0.01 s (for a slender column exactly to half; measured: ISPH
    0.38 rho g H, WCSPH 0.44, ISPH solved to 1e-9 0.37). With a per-step tolerance the warm
    start met it untouched at these steps and the pressure stayed at its first value
    (0.77 rho g H: 0 iterations a step). The bound, 0.6, lies between the two; 0.25 below."""
    h = 0.1
    s = stiff_slump(1e3, t_end=0.01, output_interval=0.0025, viscosity_solver="implicit", pressure_solver="isph",
                    force_dt_factor=0.01)
    ds = sphflow.run(s)
    f = fluid_rows(ds)
    floor = ds.y.values[-1, f] < 0.1 * h
    ratio = ds.pressure.values[-1, f][floor].mean() / (1000.0 * 9.81 * h)
    assert 0.25 < ratio < 0.6, ratio
    assert ds.pressure_iterations.values[1:].sum() > 0


def test_isph_pressure_clamp_keeps_tension_out():
    """``clamp`` (the default) keeps every fluid pressure at or above 0; without it the a/10 dam
    break's projection takes tension (measured: 32 frames with a negative pressure, the lowest
    -3,720 Pa, about -3.3 rho0 g H) and its front stays within the same 20 % of Martin & Moyce
    (8.2 % against 8.3 % clamped)."""
    a = 0.05715
    runs = {}
    for clamp in (True, False):
        s = sphflow.scenes.dam_break(column_width=a, dx=a / 10, output_interval=0.005, pressure_solver="isph",
                                     pressure_clamp=clamp)
        ds = sphflow.run(s)
        f = fluid_rows(ds)
        runs[clamp] = ds.pressure.values[:, f].min()
        rel, _ = dam_break_front_errors(ds, a)
        assert np.all(np.abs(rel) < 0.20)
    assert runs[True] >= 0.0
    assert runs[False] < -1000.0 * 9.81 * 2 * a


def test_isph_reports_the_compression_its_steps_leave():
    """The compression a step leaves, ``max(rho_sum / rho_lattice - 1, 0)`` of the summation
    density at the positions after its drift (largest and mean over the fluid, as SPlisHSPlasH's
    DFSPH measures its own), recomputed here with a k-d tree: the engine's record after the next
    step's start equals it to round-off, step by step through the a/10 dam break's collapse."""
    from sphflow.engine.arrays import FLUID
    from sphflow.runner import Simulation

    a = 0.05715
    s = sphflow.scenes.dam_break(column_width=a, dx=a / 10, t_end=1.0, output_interval=1.0, pressure_solver="isph")
    sim = Simulation(s)
    lattice, h = sim.pressure_solver.lattice_density, sim.physics.h
    seen = 0.0
    for _ in range(40):
        sim.advance(s.t_end, 1)
        st = sim.state
        rho = _kernel_sums(st.pos[:, :2], st.mass, h, s.numerics.kernel)
        c = np.maximum(rho[st.kind == FLUID] / lattice - 1.0, 0.0)
        sim.log.compression[:] = 0.0
        steps = sim.steps
        sim.advance(s.t_end, 1)
        assert sim.steps == steps + 1
        np.testing.assert_allclose(sim.log.compression, [c.max(), c.mean()], rtol=1e-9, atol=1e-15)
        seen = max(seen, c.max())
    assert seen > 0.0  # the collapse compresses the column's foot
