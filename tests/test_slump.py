"""Viscoplastic slump: the stopped deposit against the yield-stress slump relation.

Pashias et al. (1996), the slump-test relation (also the slump regime of Roussel &
Coussot 2005): a column of height H and yield stress tau0 slumps by
``s' = 1 - 2 t (1 - ln 2 t)`` with ``t = tau0 / (rho g H)``, the lower part yielding where
the stress difference ``rho g z`` exceeds ``2 tau0`` (Tresca). sphflow's yield measure
``|S| = sqrt(tr(S S) / 2)`` is von Mises: in plane strain it also yields at a stress
difference of ``2 tau0``, so the 2D column is held to Pashias's relation
(:func:`~sphflow.validation.pashias_slump`); under the axisymmetric stress of the 3D
cylinder it yields at ``sqrt(3) tau0``, so the cylinder is held to
``s' = 1 - sqrt(3) t (1 - ln(sqrt(3) t))``
(:func:`~sphflow.validation.pashias_slump_cylinder`; 0.286 at t = 0.2, against
Tresca's 0.233).

Measured with the default scheme (morris_full), Bingham with Papanastasiou time
100 sqrt(H/g), column as wide as high:

    2D, H/dx = 10: t = 0.1: s' = 0.454 (relation 0.478), t = 0.15: 0.318 (0.339), t = 0.2: 0.145 (0.233)
    2D, H/dx = 20: t = 0.1: 0.465, t = 0.15: 0.339, t = 0.2: 0.203
    3D cylinder, H/dx = 10: t = 0.2: 0.324 (von Mises relation 0.286, 0.37 dx / H off;
    Tresca's 0.233 is 0.90 dx / H off); stopped at t = 0.20 s, 151 s on one thread
    (all 2026-12-24, explicit step; docs/benchmarks.md has H/dx 30 and the other options)

The deposit top is known to within half a spacing from the particle positions and the
yield surface that sets the slump is resolved to about one spacing; the SPH slump
approaches the relation as dx shrinks. Bound: 1.25 dx / H in s'. (The plain Morris term,
which drops div(eta grad v^T), gave s' = 0.418 at t = 0.2, H/dx = 20: far too weak.)
"""

import math

import numpy as np
import pytest

import sphflow
from sphflow.validation import pashias_slump, pashias_slump_cylinder
from sphflow.fields import fluid_mask

H = 0.1
G = 9.81
RHO0 = 1000.0


pashias = pashias_slump


def slump(t_star, per_height, dim=2, **kw):
    ts = math.sqrt(H / G)
    rheology = {"model": "bingham", "tau0": t_star * RHO0 * G * H,
                "plastic_viscosity": 0.01 * RHO0 * math.sqrt(G * H) * H, "m": 100 * ts}
    s = sphflow.scenes.slump(column_width=H, column_height=H, dx=H / per_height, rheology=rheology, dim=dim, **kw)
    ds = sphflow.run(s)
    f = fluid_mask(ds)
    up = "z" if dim == 3 else "y"
    height = ds[up].values[-1, f].max() + 0.5 * s.dx
    return 1.0 - height / H, s, ds


def reference_slump(t_star, dim):
    """Pashias's relation for the plane-strain column (2D), its von Mises form for the cylinder (3D)."""
    return pashias_slump(t_star) if dim == 2 else pashias_slump_cylinder(t_star)


def _check(t_star, per_height, dim=2, **kw):
    s_sph, s, ds = slump(t_star, per_height, dim, **kw)
    ref = reference_slump(t_star, dim)
    assert abs(s_sph - ref) <= 1.25 / per_height, (s_sph, ref)
    # it stopped, and the run ended there, well before t_end
    assert ds.attrs["stopped_at_rest_s"] > 0
    assert float(ds.time[-1]) == pytest.approx(ds.attrs["stopped_at_rest_s"])
    assert float(ds.time[-1]) < 0.5 * s.t_end
    assert ds.max_speed.values[-1] < s.stop_speed


def test_slump_2d_coarse():
    _check(0.1, 10)


@pytest.mark.slow
@pytest.mark.parametrize("t_star", [0.1, 0.15, 0.2])
def test_slump_2d_three_yield_stresses(t_star):
    _check(t_star, 20)


@pytest.mark.slow
@pytest.mark.parametrize("t_star", [0.1, 0.15, 0.2])
def test_slump_2d_quadratic_gradient(t_star):
    """With the velocity gradient of a quadratic fit (``kernel_correction = "quadratic"``)
    the columns at H/dx 20 come within issue 13's 0.015 of Pashias at all three yield
    stresses: measured s' - s'_P = +0.0034 / +0.0132 / -0.0118 (off, the default:
    -0.013 / +0.0004 / -0.030). Not the default: the Roussel & Coussot spread runs 3.55 %
    long with it at H/dx 20 (docs/benchmarks.md)."""
    s_sph, _, ds = slump(t_star, 20, kernel_correction="quadratic")
    assert abs(s_sph - reference_slump(t_star, 2)) <= 0.015, s_sph
    assert ds.attrs["stopped_at_rest_s"] > 0


@pytest.mark.slow
def test_slump_3d_cylinder():
    """Against the von Mises relation 1 - sqrt(3) t (1 - ln(sqrt(3) t)) = 0.286 at t = 0.2."""
    _check(0.2, 10, dim=3, floor_length=0.3)


def test_slump_reference_by_geometry():
    # plane strain: Pashias (Tresca = von Mises there); the cylinder: von Mises, sqrt(3) for 2
    assert reference_slump(0.2, 2) == pytest.approx(1 - 0.4 * (1 - math.log(0.4)), rel=1e-12)
    assert reference_slump(0.2, 3) == pytest.approx(0.28635, abs=1e-5)
    # a weaker yield (sqrt(3) tau0 < 2 tau0) means a larger slump at every t
    for t in (0.05, 0.1, 0.2, 0.3):
        assert reference_slump(t, 3) > reference_slump(t, 2)


@pytest.mark.slow
def test_spread_regime_2d_roussel_coussot():
    """Spread (pancake) regime, Roussel & Coussot (2005), plane strain.

    A deposit much wider than high rests where the base shear stress ``rho g h |h'|`` is
    the yield stress everywhere: ``h(x) = sqrt(2 tau0 (L - |x|) / (rho g))``, so the area
    ``A = (4/3) sqrt(2 tau0 / (rho g)) L^(3/2)`` fixes the half-length ``L`` and the centre
    height ``H_f = sqrt(2 tau0 L / (rho g))`` (:func:`sphflow.analytic.spread_deposit_2d`).
    Column 2H wide, t = tau0 / (rho g H) = 0.04: L = 3.04 H, H_f = 0.49 H, L / H_f = 6.2.

    The thin-layer profile has a cusp at the centre, where it does not hold (h' is not
    small there), and the SPH deposit has a narrow spike on the symmetry line (a
    column of particles 1-2 spacings proud), so the centre height is compared as the
    mean of the top surface over |x| < L/4, against ``(8/3)(1 - (3/4)^(3/2)) H_f``.

    Measured (Bingham as in :func:`slump`, stopped at t = 0.454 s by stop_speed in all):

        H/dx:                 10       20       30
        L_sph / L - 1:     -0.00%   -1.45%   -3.3%
        mean top, |x|<L/4: -1.2%    -3.0%    +0.3%
        top at x = 0:      +12%     +17%     +18%   (the spike)
        wall, steps:       38 s 4 k 55 s 29 k 265 s 78 k

    With the arithmetic pair viscosity (the default before issue 13) the half-length moved
    away from the prediction as dx shrank (the table above); with the geometric one
    (default now) |L_sph / L - 1| is 2.5 / 1.1 / 0.34 % at H/dx 10 / 20 / 30, converging
    (test_spread_regime_converges). The bound here is a regression bound at H/dx = 20,
    twice the arithmetic run's 1.45%. The creep of the regularised law (about H / m) adds ~0.7% to L per second
    after the stop at t = 0.04 (H/dx = 10); at t = 0.02 (L / H_f = 9.8) the stop comes while the
    deposit still creeps and L_sph is 6.6% short at H/dx = 20 and 30 (3.4% short after
    3 s at H/dx = 20), which is why the test stays at t = 0.04. The mean top is bounded by half a
    spacing (0.5 dx / H_f = 5%), the uncertainty of the surface from particle positions.
    """
    per_height, t_star, width = 20, 0.04, 2 * H
    ts = math.sqrt(H / G)
    rheology = {"model": "bingham", "tau0": t_star * RHO0 * G * H,
                "plastic_viscosity": 0.01 * RHO0 * math.sqrt(G * H) * H, "m": 100 * ts}
    s = sphflow.scenes.slump(column_width=width, column_height=H, dx=H / per_height, rheology=rheology, dim=2)
    length, h_f = sphflow.analytic.spread_deposit_2d(width * H, rheology["tau0"], RHO0, G)
    assert length > 3 * h_f and 2 * length < 0.8 * 12 * H  # spread regime, and on the floor
    ds = sphflow.run(s)
    f = fluid_mask(ds)
    x, y = ds.x.values[-1, f], ds.y.values[-1, f]
    half_length = 0.5 * (x.max() - x.min()) + 0.5 * s.dx
    assert abs(half_length / length - 1.0) <= 0.03, (half_length, length)
    edges = np.arange(-0.25 * length, 0.25 * length, 2 * s.dx)
    top = [y[(x >= lo) & (x < lo + 2 * s.dx)].max() + 0.5 * s.dx for lo in edges]
    mean_top = (8.0 / 3.0) * (1.0 - 0.75**1.5) * h_f
    assert abs(np.mean(top) - mean_top) <= 0.5 * s.dx, (np.mean(top), mean_top)
    assert ds.attrs["stopped_at_rest_s"] > 0
    assert float(ds.time[-1]) < 0.5 * s.t_end
    assert ds.max_speed.values[-1] < s.stop_speed


def _spread_half_length_error(per_height):
    t_star, width = 0.04, 2 * H
    ts = math.sqrt(H / G)
    rheology = {"model": "bingham", "tau0": t_star * RHO0 * G * H,
                "plastic_viscosity": 0.01 * RHO0 * math.sqrt(G * H) * H, "m": 100 * ts}
    s = sphflow.scenes.slump(column_width=width, column_height=H, dx=H / per_height, rheology=rheology, dim=2)
    length, _ = sphflow.analytic.spread_deposit_2d(width * H, rheology["tau0"], RHO0, G)
    ds = sphflow.run(s)
    x = ds.x.values[-1, fluid_mask(ds)]
    return abs((0.5 * (x.max() - x.min()) + 0.5 * s.dx) / length - 1.0)


@pytest.mark.slow
def test_spread_regime_converges():
    """The Roussel & Coussot half-length error falls with resolution, H/dx 10 -> 20 -> 30
    (measured 2.5 / 1.1 / 0.34 % with the geometric pair viscosity; the arithmetic sum gave
    0.0 / 1.3 / 3.4 %, moving away). Each step must lower it, and H/dx = 30 be within 1 %."""
    errors = [_spread_half_length_error(n) for n in (10, 20, 30)]
    assert errors[0] > errors[1] > errors[2], errors
    assert errors[2] < 0.01, errors
