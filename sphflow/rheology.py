"""Viscosity laws: pure scalar functions ``eta(shear_rate, params)``.

Each law is a compiled scalar function of the shear rate (the deformation intensity
``|D|`` of the seed, s^-1) and a parameter vector, registered under the name used as
``rheology.model`` in the scenario. The force discretisations live in
:mod:`sphflow.forces`; they only call :func:`apparent_viscosity`.

Laws:

* ``newtonian``: ``eta = mu``.
* ``mendes_dutra``: Mendes & Dutra (2004), the seed's eq. (1.3) in dimensional form::

      eta(g) = (1 - exp(-eta0 g / tau0)) (tau0 / g + K g^(n - 1))

  ``tau0`` yield stress [Pa], ``K`` consistency [Pa s^n], ``n`` power index, ``eta0``
  plateau viscosity [Pa s]. The dimensionless form with jump number
  ``J = (eta0/tau0)(tau0/K)^(1/n) - 1`` is converted to these four numbers once, in
  the scenario spec, so both forms run the same compiled code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sphflow._jit import jit_exact

NEWTONIAN = 0
MENDES_DUTRA = 1

# Below this value of eta0 g / tau0 the Mendes-Dutra factor 1 - exp(-x) is replaced by its
# series x (1 - x/2): the relative truncation error x^2/6 is below 2e-13 there, and the
# series avoids the 0 * inf form g^(n-1) * (1 - exp(-x)) at g = 0 when n < 1.
_MD_SERIES_BELOW = 1e-6


@jit_exact
def viscosity_newtonian(shear_rate, params):
    """``eta = params[0]`` (dynamic viscosity, Pa s)."""
    return params[0]


@jit_exact
def viscosity_mendes_dutra2004(shear_rate, params):
    """Mendes & Dutra (2004): ``(1 - exp(-eta0 g/tau0)) (tau0/g + K g^(n-1))``.

    ``params = (tau0, K, n, eta0)``. Finite for every ``g >= 0``: tends to ``eta0`` as
    ``g -> 0`` (evaluated with a series there) and to ``K g^(n-1) + tau0/g`` at large
    ``g``. Never NaN for finite non-negative input.
    """
    tau0 = params[0]
    k = params[1]
    n = params[2]
    eta0 = params[3]
    g = abs(shear_rate)
    x = eta0 * g / tau0
    if x < _MD_SERIES_BELOW:
        # (1 - e^-x) tau0/g -> eta0 (1 - x/2);  (1 - e^-x) K g^(n-1) -> (eta0/tau0) K g^n (1 - x/2)
        return eta0 * (1.0 - 0.5 * x) * (1.0 + k * g**n / tau0)
    return -math.expm1(-x) * (tau0 / g + k * g ** (n - 1.0))


@jit_exact
def apparent_viscosity(law, params, shear_rate):
    """Dispatch on the law id (compiled code cannot hold a table of functions that caches)."""
    if law == MENDES_DUTRA:
        return viscosity_mendes_dutra2004(shear_rate, params)
    return viscosity_newtonian(shear_rate, params)


@dataclass(frozen=True)
class Law:
    """A registered law: its id in compiled code and its scalar function."""

    name: str
    law_id: int
    function: Callable[[float, np.ndarray], float]
    parameters: tuple[str, ...]


LAWS: dict[str, Law] = {
    "newtonian": Law("newtonian", NEWTONIAN, viscosity_newtonian, ("viscosity",)),
    "mendes_dutra": Law(
        "mendes_dutra", MENDES_DUTRA, viscosity_mendes_dutra2004, ("tau0", "K", "n", "eta0")
    ),
}


def viscosity(model: str, params: np.ndarray, shear_rate: np.ndarray | float) -> np.ndarray:
    """Vectorised NumPy-side evaluation of a registered law (analysis and tests)."""
    law = LAWS[model]
    params = np.ascontiguousarray(params, dtype=np.float64)
    g = np.atleast_1d(np.asarray(shear_rate, dtype=np.float64))
    out = np.array([apparent_viscosity(law.law_id, params, float(x)) for x in g.ravel()])
    return out.reshape(g.shape)
