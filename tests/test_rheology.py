"""Unit tier: the Mendes-Dutra law, its limits and its guards."""

import math

import numpy as np
import pytest

from sphflow.rheology import viscosity

TAU0, K, N, ETA0 = 2.0, 0.5, 0.5, 100.0
PARAMS = [TAU0, K, N, ETA0]


def closed_form(g):
    return (1 - math.exp(-ETA0 * g / TAU0)) * (TAU0 / g + K * g ** (N - 1))


@pytest.mark.parametrize("g", [1e-3, 0.1, 1.0, 10.0, 1e4])
def test_matches_closed_form(g):
    assert math.isclose(viscosity("mendes_dutra", PARAMS, g)[0], closed_form(g), rel_tol=1e-13)


def test_finite_at_zero_shear_and_tends_to_plateau():
    g = np.array([0.0, 1e-300, 1e-200, 1e-30])
    eta = viscosity("mendes_dutra", PARAMS, g)
    assert np.all(np.isfinite(eta))
    assert np.allclose(eta, ETA0, rtol=1e-12)
    # near zero the law approaches eta0 like K g^n / tau0 (the power-law part), no faster
    for gi in (1e-12, 1e-9, 1e-7):
        exact = -math.expm1(-ETA0 * gi / TAU0) * (TAU0 / gi + K * gi ** (N - 1))
        assert math.isclose(viscosity("mendes_dutra", PARAMS, gi)[0], exact, rel_tol=1e-12)


def test_series_branch_is_continuous():
    """Either side of the switch to the series near g = 0 the law agrees to ~1e-12."""
    g_switch = 1e-6 * TAU0 / ETA0
    eta = viscosity("mendes_dutra", PARAMS, np.array([g_switch * (1 - 1e-9), g_switch * (1 + 1e-9)]))
    assert abs(eta[0] / eta[1] - 1) < 1e-10


def test_stress_is_monotone_and_never_nan():
    g = np.logspace(-12, 8, 2001)
    for n in (0.2, 0.5, 1.0, 1.5):
        for eta0 in (1.0, 1e3, 1e6):
            eta = viscosity("mendes_dutra", [TAU0, K, n, eta0], g)
            assert np.all(np.isfinite(eta))
            assert np.all(np.diff(eta * g) > 0)


def test_large_shear_approaches_herschel_bulkley():
    g = np.array([10.0, 100.0, 1000.0])
    eta = viscosity("mendes_dutra", PARAMS, g)
    assert np.allclose(eta, TAU0 / g + K * g ** (N - 1), rtol=1e-12)


def test_newtonian_is_constant():
    assert np.all(viscosity("newtonian", [1.5e-3], np.array([0.0, 1.0, 1e6])) == 1.5e-3)
