"""Consistent operators (issue 13): the kernel-gradient correction and the pair viscosity.

The plain SPH sums are exact only where the kernel's support is full and its discrete
second moment is one. On the Wendland C2 lattice at h = 3 dx the moment is 0.99740, so
the Morris Laplacian is 0.26 % weak and Poiseuille's error stops at 0.26 % whatever the
resolution; at a free surface the support is cut, and the top row's velocity gradient
normal to the surface is half its value. The correction ``B_i = M_i^-1`` of
:func:`sphflow.engine.forces.correction_tensor` restores both (the gradient of a linear field
becomes exact, the Laplacian's moment one).

Measured (default kernel, this file's scenes): Poiseuille at 20 across 0.26 % -> 2.2e-6
(explicit) and 4.6e-5 (implicit viscous step) at 1 s; the top row's |D| of a linear field
-50 % -> round-off. Bingham channel at 20 across 1.1 % with the arithmetic pair viscosity,
0.53 % with the geometric one.
"""

import numpy as np
import pytest

import sphflow
from sphflow import validation
from sphflow.fields import FLUID
from sphflow.engine.kernels import _lattice_pairs
from sphflow.runner import Simulation

from conftest import fluid_rows, relative_l2

WIDTH, FORCE, NU = 1e-3, 1e-4, 1e-6


def _lattice_moment(kernel="wendland_c2", h_over_dx=3.0):
    """``-sum_j V_j F(r_j) x_j^2`` over the 2D unit lattice (dx = 1): the Laplacian's moment."""
    offsets, f = _lattice_pairs(kernel, 2, h_over_dx)
    return float(-(f * offsets[:, 0] ** 2).sum())


def _poiseuille(n, **numerics):
    s = sphflow.scenes.poiseuille(width=WIDTH, dx=WIDTH / n, body_force=FORCE, t_end=1.0, **numerics)
    ds = sphflow.run(s)
    return validation.poiseuille_error(ds, WIDTH, FORCE, NU), ds


def test_poiseuille_error_is_the_lattice_moment_and_the_correction_removes_it():
    """Without the correction the error is the moment's defect (0.26 %); with it (the
    Poiseuille scene's default for a Newtonian fluid), below the issue's 0.02 % (measured
    2.2e-6: the time discretisation and the wall fit)."""
    assert sphflow.scenes.poiseuille().numerics.kernel_correction == "full"
    bingham = {"model": "bingham", "tau0": 1e-3, "plastic_viscosity": 0.01, "m": 50.0}
    # a shear-dependent law: with the pair shear rate, or (implicit step, where the pair
    # rule is not available) without the correction
    num = sphflow.scenes.poiseuille(rheology=bingham).numerics
    assert num.kernel_correction == "full" and num.viscosity_mean == "pair_shear_rate"
    num = sphflow.scenes.poiseuille(rheology=bingham, viscosity_solver="implicit").numerics
    assert num.kernel_correction == "off" and num.viscosity_mean == "geometric"
    defect = 1.0 - _lattice_moment()
    assert defect == pytest.approx(0.0026, abs=2e-4)
    plain, _ = _poiseuille(20, kernel_correction=False)
    assert plain == pytest.approx(defect, rel=0.05)
    corrected, ds = _poiseuille(20, kernel_correction=True)
    assert corrected < 2e-4
    assert corrected < 0.01 * plain
    # the start-up: better than the plain run at every frame. Measured 0.19 % at t = 0.05 s,
    # decaying at about 7 /s to 2e-6 at 1 s (the plain run: 0.22-0.26 % at every frame). Not
    # the operator's error, which the final value bounds; the cause of the early part is
    # not established (the slowest mode alone would decay at pi^2 nu / W^2 = 9.9 /s)
    _, ds_plain = _poiseuille(20, kernel_correction=False)
    frames = [validation.poiseuille_error(ds, WIDTH, FORCE, NU, frame=k) for k in range(1, ds.sizes["time"])]
    plain_frames = [validation.poiseuille_error(ds_plain, WIDTH, FORCE, NU, frame=k)
                    for k in range(1, ds.sizes["time"])]
    assert all(c < p for c, p in zip(frames, plain_frames)), (frames, plain_frames)


def test_correction_composes_with_the_implicit_viscous_step():
    """The implicit operator uses the same corrected pair coefficient (its matrix-free
    product and its Jacobi diagonal): at 1 s 4.6e-5 measured, against 0.25 % without."""
    corrected, _ = _poiseuille(20, kernel_correction=True, viscosity_solver="implicit")
    plain, _ = _poiseuille(20, viscosity_solver="implicit", kernel_correction=False)
    assert corrected < 2e-4 < plain


def _resting_column_shear_rate(correction, dx, velocity):
    """A 0.1 m Newtonian column at rest given the fluid velocities ``velocity(positions)``
    and evaluated once: ``|D|``, ``y``, the fluid rows, those further than h from its sides,
    and h."""
    s = sphflow.scenes.slump(column_width=0.1, column_height=0.1, dx=dx, kernel_correction=correction,
                             rheology={"model": "newtonian", "viscosity": 1.0})
    sim = Simulation(s)
    st = sim.state
    fluid = st.kind == FLUID
    st.vel[fluid] = velocity(st.pos[fluid])
    sim.evaluate(with_gradient=True)
    h = sim.derived.h
    x = st.pos[:, 0]
    centre = 0.5 * (x[fluid].min() + x[fluid].max())
    return st.shear_rate, st.pos[:, 1], fluid, fluid & (np.abs(x - centre) < 0.05 - h), h


def test_free_surface_gradient_of_a_linear_field():
    """A resting column given the velocity v = A x: its top row has a cut kernel support
    (moment about 0.5 normal to the surface), so the plain |D| there is about half the exact
    value; with the correction every row away from the floor and the corners is exact,
    the same with it in the gradient alone ("gradient")."""
    a = np.array([[0.3, 1.1, 0.0], [-0.4, -0.3, 0.0], [0.0, 0.0, 0.0]])
    d = a + a.T
    exact = np.sqrt(0.5 * np.sum(d * d))
    out = {}
    dx = 0.01
    for corrected in ("off", "gradient", "full"):
        shear_rate, y, fluid, middle, h = _resting_column_shear_rate(corrected, dx, lambda pos: pos @ a.T)
        away = middle & (y > y[fluid].min() + h)
        top = away & (y > y[fluid].max() - 0.5 * dx)
        assert top.sum() >= 3 and away.sum() > 20
        out[corrected] = (shear_rate[top] / exact - 1, shear_rate[away] / exact - 1)
    top_plain, _ = out["off"]
    top_corr, away_corr = out["full"]
    assert np.array_equal(out["gradient"][0], top_corr) and np.array_equal(out["gradient"][1], away_corr)
    assert np.all(top_plain < -0.2), top_plain  # the cut support: far too low
    assert np.abs(away_corr).max() < 1e-9, np.abs(away_corr).max()
    assert np.abs(top_corr).max() < 1e-9


def test_corrected_gradient_overshoots_where_the_surface_shear_vanishes():
    """Why the correction in the gradient alone is not the slumps' default: under a
    traction-free surface the shear falls to zero (u = a (y_s - y)^2, y_s half a spacing
    above the top row), and the corrected one-sided gradient, the slope of a linear fit
    over the cut support, reads the profile's curvature as shear. Measured at H/dx 20 on
    the top / second row: plain +15 / -5.5 %, corrected +131 / +12 % (exact below); the
    Roussel & Coussot spread, a layer with such a surface, runs 5.3 % long with it at
    H/dx 20 against 0.35 % (docs/benchmarks.md). The quadratic fit ("quadratic") is exact
    for this profile on every row."""
    dx = 0.005

    def lubrication(pos):
        u = np.zeros_like(pos)
        u[:, 0] = (pos[:, 1].max() + 0.5 * dx - pos[:, 1]) ** 2
        return u

    errors = {}
    for mode in ("off", "gradient", "quadratic"):
        shear_rate, y, fluid, middle, _ = _resting_column_shear_rate(mode, dx, lubrication)
        top = y[fluid].max() + 0.5 * dx
        rows = []
        for k in range(3):
            row = middle & (np.abs(y - (top - (k + 0.5) * dx)) < 0.25 * dx)
            rows.append(shear_rate[row].mean() / (2 * (k + 0.5) * dx) - 1)
        errors[mode] = rows
    assert abs(errors["off"][0]) < 0.2 and abs(errors["off"][1]) < 0.1, errors
    assert errors["gradient"][0] > 1.0 and errors["gradient"][1] > 0.1, errors
    assert abs(errors["gradient"][2]) < 1e-3, errors  # its support whole (the first missing row at h): exact
    assert np.abs(errors["quadratic"]).max() < 1e-9, errors


def test_geometric_pair_viscosity_on_a_bingham_channel():
    """Wall stress 2.5 tau0, 20 across (tests/test_viscoplastic.py's Bingham case): the plug
    edge is a jump of the viscosity; the arithmetic pair sum lets the stiff side dominate
    (1.1 % slow), the geometric mean 0.53 %. Bound 0.8 %: 1.5x the measured value, below the
    arithmetic one."""
    from test_viscoplastic import BINGHAM, BODY_FORCE, RHO0, WIDTH as W
    from sphflow.analytic import channel_profile

    errors = {}
    for mean in ("arithmetic", "geometric"):
        s = sphflow.scenes.poiseuille(width=W, dx=W / 20, body_force=BODY_FORCE, rheology=BINGHAM, rho0=RHO0,
                                      t_end=0.15, output_interval=0.075, viscosity_mean=mean,
                                      kernel_correction=False)
        ds = sphflow.run(s)
        f = fluid_rows(ds)
        y, u = ds.y.values[-1, f], ds.vx.values[-1, f]
        law = s.material.rheology
        errors[mean] = relative_l2(u, channel_profile(y, W, BODY_FORCE, RHO0, law.model, law.law_parameters()))
    assert errors["geometric"] < 0.008 < errors["arithmetic"], errors


def _md_j10_channel_error(n, **numerics):
    """benchmarks/cost_error.py's Mendes-Dutra J = 10 channel (n = 0.5, wall stress 2.5 tau0) at t = 0.4 s."""
    tau0, width = 1e-3, 1e-3
    force = 2 * 2.5 * tau0 / (1000.0 * width)
    law = {"model": "mendes_dutra", "J": 10.0, "n": 0.5, "shear_rate_scale": 0.1, "viscosity_scale": tau0 / 0.1}
    s = sphflow.scenes.poiseuille(width=width, dx=width / n, body_force=force, rheology=law, t_end=0.4,
                                  output_interval=0.2, **numerics)
    return validation.channel_error(sphflow.run(s), s, width, force)


def test_yield_stress_channel_defaults_on_mendes_dutra_j10():
    """The channel scene's defaults for a shear-dependent law (kernel correction, the pair
    viscosity at the pair's shear rate) against the geometric mean with the plain kernel
    (the defaults before), at 10 across (cheap; the plug edge is 2 dx from the wall there).
    Measured 2.80 % against 10.3 % (20 / 40 across: 0.55 / 0.20 % against 2.26 / 0.58 %,
    docs/benchmarks.md). Bound: 1.5x the new value, below the old one."""
    new = _md_j10_channel_error(10)
    old = _md_j10_channel_error(10, kernel_correction=False, viscosity_mean="geometric")
    assert new < 0.042 < 0.08 < old, (new, old)
    # the correction alone does not do it (measured 10.6 %)
    corrected_only = _md_j10_channel_error(10, viscosity_mean="geometric")
    assert corrected_only > 2 * new, (corrected_only, new)


def test_correction_tensor_against_numpy():
    """The closed forms of :func:`sphflow.engine.forces.correction_tensor` (2D and 3D smallest
    eigenvalue, inverse, relaxation) against numpy on random symmetric positive moments,
    from nearly singular to full (so the relaxation's three regimes are all met)."""
    from sphflow.engine.forces import correction_tensor

    rng = np.random.default_rng(13)
    seen = set()
    for dim in (2, 3):
        for _ in range(300):
            q, _r = np.linalg.qr(rng.normal(size=(dim, dim)))
            m = q @ np.diag(rng.uniform(0.05, 1.2, dim)) @ q.T
            lam = np.linalg.eigvalsh(m).min()
            w = np.clip((lam - 0.2) / 0.2, 0.0, 1.0)
            seen.add(0 if w == 0 else 2 if w == 1 else 1)
            ref = np.eye(3)
            ref[:dim, :dim] = w * np.linalg.inv(m) + (1 - w) * np.eye(dim) if w > 0 else np.eye(dim)
            full = np.zeros((3, 3))
            full[:dim, :dim] = m
            b = correction_tensor(full[0, 0], full[1, 1], full[2, 2], full[0, 1], full[0, 2], full[1, 2], dim)
            got = np.array([[b[0], b[3], b[4]], [b[3], b[1], b[5]], [b[4], b[5], b[2]]])
            assert np.allclose(got, ref, rtol=1e-9, atol=1e-9), (dim, m, got, ref)
    assert seen == {0, 1, 2}
