"""Viscosity laws: pure scalar functions ``eta(shear_rate, params)``.

Each law is a compiled scalar function of the shear rate ``g`` (the deformation intensity
``|D|`` of the seed, s^-1) and a parameter vector, registered under the name used as
``rheology.model`` in the scenario. The force discretisations live in
:mod:`sphflow.engine.forces`; they only call :func:`apparent_viscosity`. Every law is finite for
every ``g >= 0`` (no NaN, no infinity at rest), and its stress ``eta(g) g`` increases with
``g`` within the parameter bounds the spec enforces.

Laws (``params`` in this order):

* ``newtonian`` ``(mu)``: ``eta = mu``.
* ``mendes_dutra`` ``(tau0, K, n, eta0)``: Mendes & Dutra (2004), the seed's eq. (1.3) in
  dimensional form ``(1 - exp(-eta0 g / tau0)) (tau0 / g + K g^(n - 1))``; tends to
  ``eta0`` as ``g -> 0`` (like ``K g^n / tau0`` above it) and to Herschel-Bulkley as
  ``eta0 / tau0 -> inf``. The jump-number form is converted to these numbers in the spec.
* ``bingham`` ``(tau0, mu_p, m)``: Papanastasiou (1987) regularisation
  ``mu_p + tau0 (1 - exp(-m g)) / g``; ``-> mu_p + tau0 m`` at rest, exact Bingham as
  ``m -> inf``.
* ``herschel_bulkley`` ``(tau0, K, n, m)``: ``tau0 (1 - exp(-m g)) / g + K max(g, 1/m)^(n-1)``,
  Papanastasiou on the yield term and the power-law term held at its value at
  ``g = 1/m`` below it (so it stays finite for ``n < 1``); ``-> tau0 m + K m^(1-n)`` at rest.
* ``power_law`` ``(K, n, eta_min, eta_max)``: ``K g^(n-1)`` clipped to ``[eta_min, eta_max]``.
* ``cross`` ``(eta0, eta_inf, lam, m)``: Cross (1965) ``eta_inf + (eta0 - eta_inf) / (1 + (lam g)^m)``.
* ``carreau`` ``(eta0, eta_inf, lam, n)``: Carreau (1972)
  ``eta_inf + (eta0 - eta_inf) (1 + (lam g)^2)^((n - 1) / 2)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._jit import jit_exact

NEWTONIAN = 0
MENDES_DUTRA = 1
BINGHAM = 2
HERSCHEL_BULKLEY = 3
POWER_LAW = 4
CROSS = 5
CARREAU = 6

# Below this value of the exponent x in 1 - exp(-x) the factor is replaced by its series
# x (1 - x/2): the relative truncation error x^2/6 is below 2e-13 there, and the series
# avoids the 0 * inf form g^(n-1) * (1 - exp(-x)) at g = 0 when n < 1.
_SERIES_BELOW = 1e-6


@jit_exact
def _one_minus_exp_over(x, g, scale):
    """``(1 - exp(-x)) / g`` with ``x = scale * g``: ``scale (1 - x/2)`` near 0, never 0/0."""
    if x < _SERIES_BELOW:
        return scale * (1.0 - 0.5 * x)
    return -math.expm1(-x) / g


@jit_exact
def viscosity_newtonian(shear_rate, params):
    """``eta = mu``."""
    return params[0]


@jit_exact
def _mendes_dutra(tau0, k, n, eta0, g):
    a = eta0 / tau0
    # (1 - e^-ag) (tau0/g + K g^(n-1)) = [(1 - e^-ag)/g] (tau0 + K g^n)
    return _one_minus_exp_over(a * g, g, a) * (tau0 + k * g**n)


@jit_exact
def viscosity_mendes_dutra2004(shear_rate, params):
    """Mendes & Dutra (2004): ``(1 - exp(-eta0 g/tau0)) (tau0/g + K g^(n-1))``, ``params = (tau0, K, n, eta0)``."""
    return _mendes_dutra(params[0], params[1], params[2], params[3], abs(shear_rate))


@jit_exact
def viscosity_bingham_papanastasiou1987(shear_rate, params):
    """Papanastasiou (1987) Bingham: ``mu_p + tau0 (1 - exp(-m g)) / g``, ``params = (tau0, mu_p, m)``."""
    tau0 = params[0]
    mu_p = params[1]
    m = params[2]
    g = abs(shear_rate)
    return mu_p + tau0 * _one_minus_exp_over(m * g, g, m)


@jit_exact
def viscosity_herschel_bulkley(shear_rate, params):
    """Regularised Herschel-Bulkley: ``tau0 (1 - exp(-m g))/g + K max(g, 1/m)^(n-1)``, ``params = (tau0, K, n, m)``."""
    tau0 = params[0]
    k = params[1]
    n = params[2]
    m = params[3]
    g = abs(shear_rate)
    return tau0 * _one_minus_exp_over(m * g, g, m) + k * max(g, 1.0 / m) ** (n - 1.0)


@jit_exact
def viscosity_power_law(shear_rate, params):
    """Ostwald-de Waele ``K g^(n-1)`` clipped to ``[eta_min, eta_max]``, ``params = (K, n, eta_min, eta_max)``."""
    # at rest the power law is 0 or infinite (n > 1 or n < 1): evaluating just above zero
    # lands on the clip instead, finite for every n in the spec's (0, 2]
    g = max(abs(shear_rate), 1e-300)
    return min(max(params[0] * g ** (params[1] - 1.0), params[2]), params[3])


@jit_exact
def viscosity_cross1965(shear_rate, params):
    """Cross (1965): ``eta_inf + (eta0 - eta_inf) / (1 + (lam g)^m)``, ``params = (eta0, eta_inf, lam, m)``."""
    return params[1] + (params[0] - params[1]) / (1.0 + (params[2] * abs(shear_rate)) ** params[3])


@jit_exact
def viscosity_carreau1972(shear_rate, params):
    """Carreau (1972): ``eta_inf + (eta0 - eta_inf)(1 + (lam g)^2)^((n-1)/2)``, ``params = (eta0, eta_inf, lam, n)``."""
    x = params[2] * abs(shear_rate)
    return params[1] + (params[0] - params[1]) * (1.0 + x * x) ** (0.5 * (params[3] - 1.0))


@jit_exact
def apparent_viscosity(law, params, shear_rate):
    """Dispatch on the law id (compiled code cannot hold a table of functions that caches)."""
    if law == MENDES_DUTRA:
        return viscosity_mendes_dutra2004(shear_rate, params)
    if law == BINGHAM:
        return viscosity_bingham_papanastasiou1987(shear_rate, params)
    if law == HERSCHEL_BULKLEY:
        return viscosity_herschel_bulkley(shear_rate, params)
    if law == POWER_LAW:
        return viscosity_power_law(shear_rate, params)
    if law == CROSS:
        return viscosity_cross1965(shear_rate, params)
    if law == CARREAU:
        return viscosity_carreau1972(shear_rate, params)
    return viscosity_newtonian(shear_rate, params)


# Temperature dependence (``thermal`` vectors, built by :func:`thermal_parameters`)
ISOTHERMAL = 0
JUMP_RAMP = 1  # (1, J_solid, J_liquid, T_solid, T_liquid, eta_s)
ARRHENIUS = 2  # (2, T_a, T_ref, 0, 0, 0)
THERMAL_SIZE = 6
# exp() argument cap of the Arrhenius factor: e^200 = 7e86 is far beyond any viscosity a
# run can step, yet finite, so a cold particle slows the run instead of making it inf/NaN
_ARRHENIUS_CAP = 200.0


@jit_exact
def plateau_viscosity(law, params, thermal, temperature):
    """The temperature-dependent plateau viscosity (Mendes-Dutra ``eta0``, Newtonian ``mu``).

    Jump ramp: ``eta0 = (J(T) + 1) eta_s`` with ``J`` linear in ``T`` between
    ``(T_solid, J_solid)`` and ``(T_liquid, J_liquid)`` and clamped outside; Arrhenius:
    the law's own value times ``exp(T_a (1/T - 1/T_ref))``.
    """
    mode = thermal[0]
    if mode == JUMP_RAMP:
        f = (temperature - thermal[3]) / (thermal[4] - thermal[3])
        f = min(max(f, 0.0), 1.0)
        return (thermal[1] + (thermal[2] - thermal[1]) * f + 1.0) * thermal[5]
    base = params[3] if law == MENDES_DUTRA else params[0]
    x = thermal[1] * (1.0 / temperature - 1.0 / thermal[2])
    return base * math.exp(min(x, _ARRHENIUS_CAP))


@jit_exact
def viscosity_at(law, params, thermal, temperature, shear_rate):
    """``eta(g)`` of the law at a particle's temperature (the law alone when isothermal)."""
    if thermal[0] == ISOTHERMAL:
        return apparent_viscosity(law, params, shear_rate)
    eta0 = plateau_viscosity(law, params, thermal, temperature)
    if law == MENDES_DUTRA:
        return _mendes_dutra(params[0], params[1], params[2], eta0, abs(shear_rate))
    return eta0


@jit_exact
def invert_stress(tau, law, params):
    """Shear rates ``g >= 0`` with ``eta(g) g = tau`` by bisection on ``log g`` (stress monotone in g)."""
    out = np.zeros(tau.size)
    for i in range(tau.size):
        if tau[i] <= 0.0:
            continue
        lo = -60.0
        hi = 60.0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            g = math.exp(mid)
            if apparent_viscosity(law, params, g) * g > tau[i]:
                hi = mid
            else:
                lo = mid
        out[i] = math.exp(0.5 * (lo + hi))
    return out


def thermal_parameters(material) -> np.ndarray:
    """The ``thermal`` vector of a :class:`~sphflow.spec.Material` (all zeros: isothermal)."""
    out = np.zeros(THERMAL_SIZE)
    th = material.thermal
    if th is None:
        return out
    if th.model == "jump_ramp":
        tau0, k, n, _ = material.rheology.dimensional()
        eta_s = tau0 / (tau0 / k) ** (1.0 / n)
        out[:] = (JUMP_RAMP, th.J_solid, th.J_liquid, th.T_solid, th.T_liquid, eta_s)
    else:
        out[:3] = (ARRHENIUS, th.activation_temperature, th.reference_temperature)
    return out


class Law(NamedTuple):
    """A registered law: its name in the spec and its id in compiled code."""

    name: str
    law_id: int


LAWS: dict[str, Law] = {
    name: Law(name, law_id)
    for name, law_id in (
        ("newtonian", NEWTONIAN), ("mendes_dutra", MENDES_DUTRA), ("bingham", BINGHAM),
        ("herschel_bulkley", HERSCHEL_BULKLEY), ("power_law", POWER_LAW), ("cross", CROSS), ("carreau", CARREAU),
    )
}


def viscosity(model: str, params, shear_rate) -> np.ndarray:
    """Vectorised NumPy-side evaluation of a registered law (analysis and tests)."""
    law = LAWS[model]
    params = np.ascontiguousarray(params, dtype=np.float64)
    g = np.atleast_1d(np.asarray(shear_rate, dtype=np.float64))
    out = np.array([apparent_viscosity(law.law_id, params, float(x)) for x in g.ravel()])
    return out.reshape(g.shape)
