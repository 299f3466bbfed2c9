"""Unit tier: the Mendes-Dutra law, its limits and its guards."""

import math

import numpy as np
import pytest

from sphflow.engine.rheology import viscosity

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


# --------------------------------------------------------------------- the whole family

G = np.logspace(-12, 8, 1201)
CASES = {
    "newtonian": [1e-3],
    "mendes_dutra": [2.0, 0.5, 0.5, 100.0],
    "bingham": [2.0, 0.1, 1000.0],
    "herschel_bulkley": [2.0, 0.5, 0.5, 1000.0],
    "power_law": [0.5, 0.5, 1e-6, 1e6],
    "cross": [10.0, 0.01, 1.0, 0.8],
    "carreau": [10.0, 0.01, 1.0, 0.4],
}


def test_every_registered_law_has_a_case():
    from sphflow.engine.rheology import LAWS

    assert set(CASES) == set(LAWS)


@pytest.mark.parametrize("model", sorted(CASES))
def test_finite_everywhere_and_stress_monotone(model):
    p = CASES[model]
    eta = viscosity(model, p, np.concatenate([[0.0], G]))
    assert np.all(np.isfinite(eta)) and np.all(eta > 0)
    stress = eta[1:] * G
    assert np.all(np.diff(stress) >= 0)


@pytest.mark.parametrize("g", [1e-4, 0.3, 7.0, 2e3])
def test_closed_forms(g):
    tau0, mu_p, m, k, n = 2.0, 0.1, 1000.0, 0.5, 0.5
    checks = {
        "bingham": ([tau0, mu_p, m], mu_p + tau0 * (1 - math.exp(-m * g)) / g),
        "herschel_bulkley": ([tau0, k, n, m], tau0 * (1 - math.exp(-m * g)) / g + k * max(g, 1 / m) ** (n - 1)),
        "power_law": ([k, n, 1e-6, 1e6], min(max(k * g ** (n - 1), 1e-6), 1e6)),
        "cross": ([10.0, 0.01, 1.0, 0.8], 0.01 + (10.0 - 0.01) / (1 + (1.0 * g) ** 0.8)),
        "carreau": ([10.0, 0.01, 1.0, 0.4], 0.01 + (10.0 - 0.01) * (1 + g * g) ** ((0.4 - 1) / 2)),
    }
    for model, (p, exact) in checks.items():
        assert math.isclose(viscosity(model, p, g)[0], exact, rel_tol=1e-12), model


def test_limits_at_rest():
    assert math.isclose(viscosity("bingham", [2.0, 0.1, 1000.0], 0.0)[0], 0.1 + 2.0 * 1000.0, rel_tol=1e-12)
    assert math.isclose(viscosity("herschel_bulkley", [2.0, 0.5, 0.5, 1000.0], 0.0)[0],
                        2.0 * 1000.0 + 0.5 * 1000.0**0.5, rel_tol=1e-12)
    assert viscosity("power_law", [0.5, 0.5, 1e-6, 1e6], 0.0)[0] == 1e6
    assert viscosity("power_law", [0.5, 1.5, 1e-6, 1e6], 0.0)[0] == 1e-6
    assert viscosity("cross", [10.0, 0.01, 1.0, 0.8], 0.0)[0] == 10.0
    assert viscosity("carreau", [10.0, 0.01, 1.0, 0.4], 0.0)[0] == 10.0


def test_mendes_dutra_large_jump_number_is_herschel_bulkley():
    """As J (eta0 / tau0 at fixed scales) grows, 1 - exp(-eta0 g / tau0) -> 1 at any g > 0."""
    g = np.array([1e-3, 0.1, 10.0])
    hb = TAU0 / g + K * g ** (N - 1)
    for eta0, tol in ((1e4, 0.01), (1e6, 1e-6), (1e9, 1e-12)):
        md = viscosity("mendes_dutra", [TAU0, K, N, eta0], g)
        assert np.allclose(md, hb, rtol=tol), eta0


def test_mendes_dutra_with_n_one_is_bingham_like():
    """n = 1: (1 - e^-mg)(tau0/g + K) differs from Papanastasiou's Bingham with mu_p = K,
    m = eta0/tau0 only by K e^-mg, which vanishes once the material has yielded."""
    eta0 = 100.0
    m = eta0 / TAU0
    g = np.logspace(-6, 3, 200)
    md = viscosity("mendes_dutra", [TAU0, K, 1.0, eta0], g)
    bingham = viscosity("bingham", [TAU0, K, m], g)
    assert np.allclose(md, bingham - K * np.exp(-m * g), rtol=1e-12)
    yielded = m * g > 40
    assert np.allclose(md[yielded], bingham[yielded], rtol=1e-15)
