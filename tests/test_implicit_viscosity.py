"""The implicit viscous step against the explicit one, and the explicit step's stability bound.

Each implicit run is compared with the explicit scheme on the same scene, so a broken
operator, a wrong sign of the walls' part or a lost half-kick shows up as a different
flow; tolerances are relative to the explicit run's own error against the reference.
"""

import numpy as np
import pytest
from pydantic import ValidationError

import sphflow
from sphflow.fields import FLUID, fluid_mask
from sphflow.runner import Simulation
from sphflow.validation import couette_error, poiseuille_error

from conftest import dense_operator, stiff_slump
from dense import pcg_iterations, viscous_preconditioners

WIDTH, NU, FORCE = 1e-3, 1e-6, 1e-4


def _frame_errors(ds, error, *args):
    return np.array([error(ds, *args, frame=k) for k in range(1, ds.sizes["time"])])


def test_poiseuille_start_up_at_every_frame():
    """Plane Poiseuille from rest, 20 across, to 1 s (W^2 / nu): the implicit step (5x
    longer steps, set by the sound speed) follows the start-up series at every frame
    within 10 % of the explicit scheme's error (0.22-0.26 %, mostly the kernel's lattice
    moment). Measured: 0.05-0.23 % in the first 0.25 s. Backward Euler (theta = 1) is
    1.4x the explicit error at the first frame and theta = 0.6 1.4x too: the theta = 0.55
    default is what keeps the transient. Without the kernel correction (the scene's
    default now): with it, both lose the moment's 0.26 %, and the implicit run's error at 1 s
    is 1.0e-6 against the explicit 2.5e-6 at the solve's default tolerance, 1e-5 of the body
    force (3.3e-5 at 1e-4, where it grew over the last frames as the flow settled)."""
    runs = {}
    for solver in ("explicit", "implicit"):
        s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 20, body_force=FORCE, t_end=1.0,
                                      viscosity_solver=solver, kernel_correction=False)
        runs[solver] = sphflow.run(s)
    exp, imp = (_frame_errors(runs[k], poiseuille_error, WIDTH, FORCE, NU) for k in ("explicit", "implicit"))
    assert np.all(imp <= 1.1 * exp), (imp, exp)
    # the default explicit factor 0.04: 5x the implicit steps here (10x at the old 0.02)
    assert runs["implicit"].attrs["steps"] * 3 < runs["explicit"].attrs["steps"]
    assert runs["implicit"].attrs["implicit_viscous_steps"] == runs["implicit"].attrs["steps"]
    assert runs["implicit"].viscous_iterations.values[1:].min() > 0
    assert runs["implicit"].viscous_residual.values.max() <= s.numerics.implicit_tolerance  # over the body force


def _couette_runs(wall_velocity, across, t_end, runs, **kw):
    """Couette start-up frame errors for each (solver, explicit factor, numerics) of ``runs``."""
    errs = {}
    for solver, factor, extra in runs:
        s = sphflow.scenes.couette(width=WIDTH, dx=WIDTH / across, wall_velocity=wall_velocity, t_end=t_end,
                                   viscosity_solver=solver, viscous_dt_factor=factor, **kw, **extra)
        ds = sphflow.run(s)
        errs[solver, factor, tuple(extra.items())] = _frame_errors(ds, couette_error, WIDTH, wall_velocity, NU)
    return errs


# the theta scheme with one wall pass and without its time-error control: the steps the sound limit sets
THETA_ONE_PASS = {"implicit_time_scheme": "theta", "implicit_wall_passes": 1, "implicit_time_tolerance": 1.0}


def test_couette_start_up_at_every_frame():
    """Couette start-up (wall-driven: the residual is measured on nu U / W^2), 20 across, to
    0.5 s, against the series at every frame, the implicit step (TR-BDF2 with the ghosts
    refitted once, the defaults with constant viscosity) against the explicit error at
    dt -> 0 (Richardson, first order, from the factors 0.01 and 0.005). The explicit run at
    its default factor is no reference in the later frames: its error is low there by a
    cancellation (its first-order time error offsets the spatial one; frame 7 0.013 % at
    0.04 against 0.113 % at dt -> 0), while the implicit one does not move with its step.
    Measured: the implicit 1.00-1.08x of the dt -> 0 explicit at every frame, the wall's
    jump included. One wall pass (the ghosts a step behind) was 1.31x at the first frame,
    by the theta scheme and by TR-BDF2 alike."""
    errs = _couette_runs(1e-3, 20, 0.5, [("explicit", f, {}) for f in (0.04, 0.01, 0.005)]
                         + [("implicit", 0.04, {}), ("implicit", 0.04, THETA_ONE_PASS)])
    converged = 2.0 * errs["explicit", 0.005, ()] - errs["explicit", 0.01, ()]
    implicit = errs["implicit", 0.04, ()]
    assert np.all(np.abs(implicit / converged - 1.0) < 0.1), (implicit, converged)
    # the cancellation of the explicit run at its default factor, which the test steers clear of
    assert errs["explicit", 0.04, ()][6] < 0.3 * converged[6]
    # one wall pass: the ghosts' lag of one step, above 10 % at the first frame
    assert errs["implicit", 0.04, tuple(THETA_ONE_PASS.items())][0] > 1.2 * converged[0]


def test_slow_couette_start_up_at_every_frame():
    """The slow Couette (U = 1.25e-5, the cost-against-error case: the sound step 40x the
    explicit viscous one), 20 across, to 1 s (W^2 / nu), frames every 0.1 s, against the
    explicit error at dt -> 0 (from the factors 0.005 and 0.0025; at its default factor the
    explicit error is low by a cancellation, 0.05-0.16x of that from t = 0.2 s). The theta
    scheme has to take theta up to about 0.58 on these stiff steps so that the stiffest
    mode does not ring, and theta applies to every mode: the slow ones lose Crank-Nicolson's
    second order, and the run was 1.8-3.6x the converged explicit error (pure Crank-Nicolson
    rang after the wall's jump, 3.1 % at 0.1 s). TR-BDF2 is second order and L-stable:
    measured 0.88-1.04x at every frame. The low side is its own time error at this step
    (frame 1: 0.67x with the ghosts converged by 8 wall passes, 0.90x / 0.97x at half /
    a quarter of the step), so the bounds are 1.1x above and 0.6x below (a different flow).
    The held ghosts alone blew this run up; at 10 across, with the mirror only on rows
    coupled strongly to the walls, its row by the moving wall sat at 0.56 U (0.95 U
    expected) and the run ended 21 % off at 1 s, reported as succeeded (now 2.1e-6)."""
    errs = _couette_runs(1.25e-5, 20, 1.0, [("explicit", 0.005, {}), ("explicit", 0.0025, {}), ("implicit", 0.04, {}),
                                            ("implicit", 0.04, THETA_ONE_PASS)], output_interval=0.1)
    converged = 2.0 * errs["explicit", 0.0025, ()] - errs["explicit", 0.005, ()]
    ratio = errs["implicit", 0.04, ()] / converged
    assert np.all((ratio < 1.1) & (ratio > 0.6)), ratio
    assert np.all(errs["implicit", 0.04, tuple(THETA_ONE_PASS.items())] > 1.5 * converged)
    s = sphflow.scenes.couette(width=WIDTH, dx=WIDTH / 20, wall_velocity=1.25e-5, t_end=0.4, output_interval=0.1,
                               viscosity_solver="implicit")
    assert sphflow.run(s).attrs["steps"] < 40
    s = sphflow.scenes.couette(width=WIDTH, dx=WIDTH / 10, wall_velocity=1.25e-5, t_end=1.0, output_interval=0.25,
                               viscosity_solver="implicit")
    coarse = sphflow.run(s)
    assert couette_error(coarse, WIDTH, 1.25e-5, NU) < 1e-4  # the steady profile by 1 s (W^2 / nu): 2.1e-6


def test_poiseuille_40_across_with_the_correction_stays_bounded():
    """The Poiseuille scene's default (kernel correction) at 40 across with the implicit step:
    the start-up is monotone, so no frame may be faster than the steady centreline speed
    F W^2 / (8 nu), and by 1 s (W^2 / nu) the profile is the steady one. With the mirror only
    on rows coupled strongly to the walls a mode grew from the walls to 27x the flow's speed
    by 1 s, reported as succeeded; measured: largest speed 1.0000x, L2 1.3e-6 at 1 s (explicit
    2.8e-6; 3.9e-5 at the old solve tolerance 1e-4)."""
    s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 40, body_force=FORCE, t_end=1.0, output_interval=0.1,
                                  viscosity_solver="implicit")
    assert s.numerics.kernel_correction == "full"
    ds = sphflow.run(s)
    u_steady = FORCE * WIDTH**2 / (8 * NU)
    assert ds.max_speed.values.max() < 1.01 * u_steady
    assert poiseuille_error(ds, WIDTH, FORCE, NU) < 2e-4


# the yield-stress channels of test_viscoplastic.py: wall stress 2.5 tau0, plug half-width 0.2 W
TAU0, GAMMA_S = 1e-3, 0.1
CHANNEL_FORCE = 2 * 2.5 * TAU0 / (1000.0 * WIDTH)


def _md(j):
    return {"model": "mendes_dutra", "J": j, "n": 0.5, "shear_rate_scale": GAMMA_S, "viscosity_scale": TAU0 / GAMMA_S}


@pytest.mark.parametrize("rheology,t_end", [
    ({"model": "bingham", "tau0": TAU0, "plastic_viscosity": 0.01, "m": 50.0}, 0.12),
    (_md(1.0), 0.25),
    (_md(10.0), 0.25),
], ids=["bingham", "mendes_dutra_J1", "mendes_dutra_J10"])
def test_yield_stress_channel_error_no_worse_than_explicit(rheology, t_end):
    """Yield-stress channels from rest, 20 across, against the inverted flow curve: the
    implicit run's L2 error at most 10 % above the explicit run's (plus 0.1 % for the
    solver tolerance), and the two profiles within 1 % of the centreline speed. Both with
    the operator the implicit step takes (the explicit channel's default pair shear rate
    is explicit only)."""
    from sphflow.analytic import channel_profile

    err, profile = {}, {}
    for solver in ("explicit", "implicit"):
        s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 20, body_force=CHANNEL_FORCE, rheology=rheology,
                                      rho0=1000.0, t_end=t_end, output_interval=t_end / 2, viscosity_solver=solver,
                                      kernel_correction=False, viscosity_mean="geometric")
        ds = sphflow.run(s)
        f = fluid_mask(ds)
        y, u = ds.y.values[-1, f], ds.vx.values[-1, f]
        law = s.material.rheology
        u_ref = channel_profile(y, WIDTH, CHANNEL_FORCE, 1000.0, law.model, law.law_parameters())
        err[solver] = float(np.sqrt(np.sum((u - u_ref) ** 2) / np.sum(u_ref**2)))
        profile[solver] = u[np.argsort(y)]
    assert err["implicit"] <= 1.1 * err["explicit"] + 1e-3, err
    assert np.abs(profile["implicit"] - profile["explicit"]).max() < 0.01 * profile["explicit"].max()


def _deposit(ds):
    f = fluid_mask(ds)
    x, y = ds.x.values[-1, f], ds.y.values[-1, f]
    return y.max(), 0.5 * (x.max() - x.min())


def test_stiff_slump_deposit_matches_the_explicit_run():
    """J = 1e3 column (the stability sweep's slump at H/dx = 10): the implicit deposit's
    height and half-width within 1 % of the explicit run's, in 1/5 of its steps (at the
    default explicit factor 0.04)."""
    exp = sphflow.run(stiff_slump(1e3, viscosity_solver="explicit"))
    imp = sphflow.run(stiff_slump(1e3, viscosity_solver="implicit"))
    for a, b in zip(_deposit(imp), _deposit(exp)):
        assert a == pytest.approx(b, rel=0.01)
    assert imp.attrs["steps"] * 5 < exp.attrs["steps"]
    assert exp.attrs["steps_limited_by_viscous"] > 0.9 * exp.attrs["steps"]
    assert imp.attrs["steps_limited_by_viscous"] == 0


def test_failed_viscous_solve_stops_the_run_and_keeps_the_frames(tmp_path):
    """A solve left far above its tolerance (here one CG iteration for a 1e-10 tolerance;
    in the wild a breakdown, as the J = 1e4 slump's of d89ce52, left at 5.9e6 times its
    tolerance before it blew up) stops the run with a SimulationError that names the
    settings, not a run reported as succeeded; the frames before it stay in the file."""
    out = tmp_path / "stiff.nc"
    s = stiff_slump(1e4, viscosity_solver="implicit", implicit_max_iterations=1, implicit_tolerance=1e-10)
    with pytest.raises(sphflow.SimulationError, match="implicit viscous solve failed") as info:
        sphflow.run(s, output=out)
    err = info.value
    assert err.limit == "implicit_tolerance" and err.step >= 1
    assert "numerics.implicit_max_iterations (1)" in err.reason and "numerics.implicit_tolerance" in err.reason
    ds = sphflow.open_run(out)
    assert ds.attrs["status"] == "failed" and "implicit viscous solve failed" in ds.attrs["failure_reason"]
    assert ds.sizes["time"] >= 1 and np.all(np.isfinite(ds.y.values))


def test_picard_iterations_and_auto():
    """Iterating the law (Picard) changes the lagged deposit by under 1 %; auto takes the
    implicit step where the viscous limit is far below the others (the stiff column) and
    the explicit one where it is not (water)."""
    lagged = _deposit(sphflow.run(stiff_slump(1e3, viscosity_solver="implicit")))
    picard = sphflow.run(stiff_slump(1e3, viscosity_solver="implicit", picard_iterations=4))
    for a, b in zip(_deposit(picard), lagged):
        assert a == pytest.approx(b, rel=0.01)
    assert picard.attrs["implicit_viscous_iterations_per_step"] > 0
    # the automatic choice takes the implicit step for the whole run of the stiff column (its
    # explicit viscous limit 55x shorter than the sound limit) and the explicit one for water
    auto = sphflow.run(stiff_slump(1e3))
    assert auto.attrs["numerics_choice"].startswith("viscosity_solver = implicit (auto")
    stepped = auto.time.values > 0.0
    assert (auto.viscous_iterations.values[stepped] > 0).all()
    assert auto.attrs["steps_limited_by_viscous"] == 0
    water = sphflow.run(sphflow.scenes.dam_break(dx=0.057 / 10, t_end=0.05))
    assert water.attrs["implicit_viscous_steps"] == 0


@pytest.mark.parametrize("scene,correction", [("slump", "off"), ("periodic_channel_3d", "off"),
                                              ("slump", "gradient"), ("slump", "full")])
def test_operator_is_symmetric_and_positive_in_the_mass_inner_product(scene, correction):
    """``<y, B x>_M = <x, B y>_M`` and ``<x, B x>_M > <x, x>_M`` for random fields (fluid
    rows; walls held at zero), with a yield-stress law, the nested term, walls and, in
    3D, periodic axes: what conjugate gradients needs. With the correction in the
    gradient alone the operator is the plain one at the corrected viscosity; with the
    full correction the nested divergence takes ``T_i B_i + T_j B_j``, minus the adjoint
    of the corrected gradient (with ``(B_i + B_j)/2`` there it was 1.6e-2 off, relative)."""
    law = {"model": "mendes_dutra", "J": 100.0, "n": 0.5, "tau0": 50.0, "K": 5.0}
    if scene == "slump":
        s = sphflow.scenes.slump(dx=0.01, rheology=law, viscosity_solver="implicit", kernel_correction=correction)
    else:
        s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 8, body_force=FORCE, rheology=law, dim=3, t_end=1.0,
                                      viscosity_solver="implicit")
    sim = Simulation(s)
    iv = sim.build.module("implicit_viscosity")  # the build the run steps with
    st = sim.state
    rng = np.random.default_rng(3)
    st.vel[st.kind == FLUID] += rng.normal(scale=0.01, size=((st.kind == FLUID).sum(), 3))
    if s.dim == 2:
        st.vel[:, 2] = 0.0
    sim.evaluate(with_gradient=True)
    assert sim.physics.scheme == 2  # morris_full: the nested term is in the operator
    fluid = st.kind == FLUID
    dt = 1e3 * sim.controls.visc_factor * sim.derived.h**2 * s.material.rho0 / st.eta[fluid].max()
    x, y = (np.where(fluid[:, None], rng.normal(size=(st.n, 3)), 0.0) for _ in range(2))
    if s.dim == 2:
        x[:, 2] = y[:, 2] = 0.0
    bx, by = np.zeros_like(x), np.zeros_like(y)
    iv._pair_coefficients(st, sim.grid, sim.neighbours, sim.physics, sim.viscous_solver)
    xbx = iv._apply(st, sim.neighbours, sim.physics, sim.viscous_solver, x, bx, dt)
    iv._apply(st, sim.neighbours, sim.physics, sim.viscous_solver, y, by, dt)
    m = st.mass[:, None]
    ybx, xby = float(np.sum(m * y * bx)), float(np.sum(m * x * by))
    assert ybx == pytest.approx(xby, rel=1e-10)
    assert xbx > float(np.sum(m * x * x))  # the viscous part dissipates
    assert xbx > 10 * float(np.sum(m * x * x))  # and at this dt it dominates: a stiff system


def test_picard_update_takes_the_quadratic_fit():
    """With ``kernel_correction = "quadratic"`` the implicit step's Picard update computes
    ``|D|`` and ``eta`` from its velocity as pass A does (the same quadratic fit over the
    stored lists): given pass A's velocities it returns pass A's values, and without the
    fit (``"gradient"``'s linear one) it would not."""
    law = {"model": "mendes_dutra", "J": 100.0, "n": 0.5, "tau0": 50.0, "K": 5.0}
    s = sphflow.scenes.slump(dx=0.01, rheology=law, viscosity_solver="implicit", kernel_correction="quadratic")
    sim = Simulation(s)
    iv = sim.build.module("implicit_viscosity")  # the build the run steps with
    st = sim.state
    fluid = st.kind == FLUID
    rng = np.random.default_rng(5)
    st.vel[fluid, :2] += rng.normal(scale=0.01, size=(fluid.sum(), 2))
    sim.evaluate(with_gradient=True)
    shear, eta = st.shear_rate.copy(), st.eta.copy()
    iv._pair_coefficients(st, sim.grid, sim.neighbours, sim.physics, sim.viscous_solver)
    x = st.vvisc.copy()  # the fluid's velocities and the walls' ghost velocities, as pass A read them
    iv._update_viscosity(st, sim.grid, sim.neighbours, sim.physics, x)
    assert np.allclose(st.shear_rate[fluid], shear[fluid], rtol=1e-12, atol=0.0)
    assert np.allclose(st.eta[fluid], eta[fluid], rtol=1e-12, atol=0.0)
    linear = sim.physics._replace(quadratic=False)
    iv._update_viscosity(st, sim.grid, sim.neighbours, linear, x)
    assert np.abs(st.shear_rate[fluid] / shear[fluid] - 1).max() > 1e-3


def test_stiff_particle_among_soft_ones_keeps_the_operator_positive():
    """One particle 1e4 times stiffer than the column around it, the geometric pair mean
    (``2 sqrt(eta_i eta_j)``, 200x the soft pairs' and 1/50 of the stiff particle's eta):
    the dense operator ``B - I`` (theta = 1, dt = 1; 20 fluid particles, both components)
    in the mass inner product. With the nested term at the particle's own eta its
    rotation energy outweighs the Morris pairs (smallest eigenvalue -824 against a largest
    of 921: the implicit step's conjugate gradients broke down this way and a J = 1e4 slump
    at H/dx 20 blew up, and that choice was removed); capped by the pair viscosities it
    dissipates (smallest 0.30)."""
    law = {"model": "mendes_dutra", "J": 100.0, "n": 0.5, "tau0": 50.0, "K": 5.0}
    s = sphflow.scenes.slump(dx=0.02, rheology=law, viscosity_solver="implicit")
    sim = Simulation(s)
    iv = sim.build.module("implicit_viscosity")  # the build the run steps with
    st = sim.state
    fluid = np.flatnonzero(st.kind == FLUID)
    st.eta[fluid] = 1.0
    st.eta[fluid[np.argmin(np.hypot(st.pos[fluid, 0], st.pos[fluid, 1] - 0.05))]] = 1e4
    sim.build.module("forces").nested_viscosity_share(st, sim.neighbours, sim.physics)
    sim.viscous_solver.theta_step[0] = 1.0
    iv._pair_coefficients(st, sim.grid, sim.neighbours, sim.physics, sim.viscous_solver)
    k = dense_operator(sim, 1.0)
    assert np.abs(k - k.T).max() < 1e-12 * np.abs(k).max()
    assert np.linalg.eigvalsh(k)[0] > 0.0


def test_unstable_explicit_factor_is_refused_with_its_bound():
    """At 0.08 the explicit Morris step (Wendland C2, h = 3 dx, 2D: bound 0.0767) ends in
    noise; the spec refuses it, naming the field and the bound. The implicit step has
    no viscous limit and takes any factor."""
    with pytest.raises(ValidationError, match=r"viscous_dt_factor = 0.08 is above .* bound 0.0767"):
        sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 20, body_force=FORCE, t_end=1.0, viscous_dt_factor=0.08)
    sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 20, body_force=FORCE, t_end=1.0, viscous_dt_factor=0.08,
                              viscosity_solver="implicit")
    with pytest.raises(ValidationError, match="bound 0.1077"):
        sphflow.scenes.hydrostatic(dim=3, kernel="sextic", viscous_dt_factor=0.11)
    with pytest.raises(ValidationError, match="not stress_tensor"):
        sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 20, body_force=FORCE, t_end=1.0,
                                  viscous_scheme="stress_tensor", viscosity_solver="implicit")


def test_explicit_bound_is_sharp():
    """Just below the bound the explicit Poiseuille run to 1 s keeps its 0.26 % error;
    just above it (forced past the spec by hand) the 2 dx mode of the velocity grows into
    noise: the bound is the real limit. The mode is seeded, so the growth is the scheme's,
    not the round-off's (unseeded, the L2 error at 1.05 times the bound was 4.4 or 0.65 as
    a reordering of a product changed the round-off)."""
    from sphflow.analytic import poiseuille_startup
    from sphflow.engine.kernels import explicit_viscous_bound

    bound = explicit_viscous_bound("wendland_c2", 2, 3.0, "morris")
    errs = []
    for factor in (0.97 * bound, 1.05 * bound):
        s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / 20, body_force=FORCE, t_end=1.0)
        s.numerics.viscous_dt_factor = factor  # past the validator on purpose
        sim = Simulation(s)
        fluid = sim.state.kind == FLUID
        # seed the lattice's 2 dx modes (a 1e-8 m/s checkerboard, 1e-3 of the final speed)
        # so their growth does not hang on the round-off of the sums
        cells = np.round(sim.state.pos[:, :2] / s.dx - 0.5).astype(int).sum(axis=1)
        sim.state.vel[fluid, 0] += 1e-8 * (-1.0) ** cells[fluid]
        sim.advance(1.0, 10**6)
        ref = poiseuille_startup(sim.state.pos[fluid, 1], sim.t, WIDTH, FORCE, NU)
        errs.append(float(np.sqrt(np.sum((sim.state.vel[fluid, 0] - ref) ** 2) / np.sum(ref**2))))
    assert errs[0] < 0.005 and errs[1] > 1.0, errs


def test_coarse_level_halves_the_iterations_of_a_stiff_solid():
    """The stiff rows' coarse level (sphflow.engine.coarse) on a J = 1e4 column at rest, 20
    across, at ISPH's step of the 2D melting (1.6e-4 s: the Morris diagonal 30-130 times the
    mass): every row is stiff, one aggregate per neighbour cell (the block :func:`coarse_space`
    takes at this size), and ``M P`` symmetric positive
    definite; PCG on the dense ``M B`` (the nested term in it, which the coarse matrix leaves
    out) from a random right-hand side to 1e-6 takes at most half the iterations of the Jacobi
    preconditioner alone (measured 18 against 58; 23 against 45 on the melting's mid-run state,
    docs/benchmarks/implicit_viscosity.md). A soft column (J = 0, 1e-4 of the viscosity) has no
    stiff row: no coarse level."""
    iterations = {}
    for j in (1e4, 0.0):
        s = sphflow.scenes.melting(heat=False, J_solid=j, viscosity_solver="implicit", t_end=0.1)
        sim = Simulation(s)
        iv = sim.build.module("implicit_viscosity")
        st, nb, vs = sim.state, sim.neighbours, sim.viscous_solver
        dt = 1.6e-4
        vs.theta_step[0] = 1.0
        iv._pair_coefficients(st, sim.grid, nb, sim.physics, vs)
        jacobi, two_level, labels, inverse = viscous_preconditioners(sim, dt)
        fluid = np.flatnonzero(st.kind == FLUID)
        if j == 0.0:
            assert inverse.shape == (0, 0) and (labels == -1).all()
            continue
        cells = nb.cell_of[fluid]
        assert (labels[fluid] >= 0).all() and inverse.shape[0] == len(np.unique(cells))
        assert all(len(np.unique(labels[fluid][cells == c])) == 1 for c in np.unique(cells))
        assert np.abs(inverse - inverse.T).max() < 1e-12 * np.abs(inverse).max()
        assert np.linalg.eigvalsh(inverse)[0] > 0.0
        a = dense_operator(sim, dt) + np.diag(np.repeat(st.mass[fluid], 2))  # M B
        rhs = a @ np.random.default_rng(0).standard_normal(a.shape[0])
        iterations = {"jacobi": pcg_iterations(a, rhs, jacobi), "two_level": pcg_iterations(a, rhs, two_level)}
    assert iterations["two_level"] <= 0.5 * iterations["jacobi"], iterations
