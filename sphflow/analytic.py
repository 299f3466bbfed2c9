"""Reference solutions the validation cases are measured against.

* :func:`poiseuille_startup`: Morris, Fox & Zhu (1997) eq. (21), plane Poiseuille flow
  started from rest by a body force.
* :func:`couette_startup`: plane Couette flow started by the upper wall (separation of
  variables; e.g. Morris et al. 1997 eq. (22) for the same geometry).
* :func:`channel_profile`: steady body-force-driven channel flow of any monotone
  stress law ``tau(g) = eta(g) g``: the stress is ``rho F |y - W/2|`` across the channel,
  so the shear rate follows by inverting ``tau`` and the velocity by integrating it.
* :func:`periodic_temperature_step`: conduction from a temperature step in a column
  periodic along it (erf, with the periodic images).
* :func:`martin_moyce_front`, :func:`martin_moyce_height`: dam-break tables of Martin
  & Moyce (1952), shipped in ``sphflow/data``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sphflow.engine.rheology import LAWS, invert_stress

DATA = Path(__file__).resolve().parent / "data"


def poiseuille_startup(y, t, width: float, body_force: float, nu: float, terms: int = 200) -> np.ndarray:
    """``u(y, t)`` between fixed walls at ``y = 0`` and ``y = width``, from rest at ``t = 0``::

        u = F y (W - y) / (2 nu) - sum_{n odd} 4 F W^2 / (nu pi^3 n^3) sin(n pi y / W) exp(-n^2 pi^2 nu t / W^2)
    """
    y = np.asarray(y, dtype=np.float64)
    u = body_force * y * (width - y) / (2.0 * nu)
    for k in range(terms):
        n = 2 * k + 1
        u = u - 4.0 * body_force * width**2 / (nu * np.pi**3 * n**3) * np.sin(n * np.pi * y / width) * np.exp(
            -(n**2) * np.pi**2 * nu * t / width**2
        )
    return u


def couette_startup(y, t, width: float, wall_velocity: float, nu: float, terms: int = 400) -> np.ndarray:
    """``u(y, t)`` with the wall at ``y = width`` moving at ``U`` from ``t = 0``, the other fixed::

        u = U y / W + sum_{n >= 1} 2 U (-1)^n / (n pi) sin(n pi y / W) exp(-n^2 pi^2 nu t / W^2)
    """
    y = np.asarray(y, dtype=np.float64)
    u = wall_velocity * y / width
    for n in range(1, terms + 1):
        u = u + 2.0 * wall_velocity * (-1.0) ** n / (n * np.pi) * np.sin(n * np.pi * y / width) * np.exp(
            -(n**2) * np.pi**2 * nu * t / width**2
        )
    return u


def periodic_temperature_step(z, t, period: float, diffusivity: float, low: float, high: float,
                              images: int = 3) -> np.ndarray:
    """``T(z, t)`` in a column periodic along ``z`` with period ``L``, ``low`` on ``[0, L/2)`` and
    ``high`` on ``[L/2, L)`` at ``t = 0``: the step up at ``L/2`` and down at ``L``, each with its
    ``images`` periodic images either side::

        T = low + (high - low) / 2 sum_m [erf((z - L/2 - m L) / s) - erf((z - L - m L) / s)],  s = 2 sqrt(alpha t)
    """
    from scipy.special import erf

    z = np.asarray(z, dtype=np.float64)
    spread = 2.0 * math.sqrt(diffusivity * t)
    temp = np.full_like(z, low)
    for m in range(-images, images + 1):
        temp += 0.5 * (high - low) * (erf((z - period / 2 - m * period) / spread) - erf((z - period - m * period) / spread))
    return temp


def shear_rate_for_stress(tau, model: str, params) -> np.ndarray:
    """Invert the flow curve ``tau(g) = eta(g) g`` of a registered law."""
    tau = np.ascontiguousarray(tau, dtype=np.float64)
    return invert_stress(tau.ravel(), LAWS[model].law_id, np.ascontiguousarray(params, np.float64)).reshape(tau.shape)


def channel_profile(y, width: float, body_force: float, rho0: float, model: str, params, samples: int = 4001):
    """Steady velocity of a generalised Newtonian fluid driven by ``body_force`` between fixed walls.

    ``|tau(y)| = rho0 F |y - W/2|``; ``g(y) = tau^-1(|tau(y)|)``; ``u(y) = int_0^y g`` for the
    lower half, mirrored. Integrated on ``samples`` points with the trapezoid rule (the
    profile is smooth; 4001 points give ~1e-7 relative accuracy) and interpolated to ``y``.
    """
    yy = np.linspace(0.0, 0.5 * width, samples)
    tau = rho0 * body_force * (0.5 * width - yy)
    g = shear_rate_for_stress(tau, model, params)
    u_half = np.concatenate([[0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(yy))])
    y = np.asarray(y, dtype=np.float64)
    yq = np.where(y <= 0.5 * width, y, width - y)
    return np.interp(yq, yy, u_half)


def _read_csv(path: Path) -> np.ndarray:
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        try:
            rows.append([float(v) for v in line.split(",")])
        except ValueError:
            continue  # the header
    return np.array(rows)


def martin_moyce_front() -> np.ndarray:
    """Martin & Moyce (1952) Table 2, n^2 = 2: columns ``T = t sqrt(2 g / a)``, ``Z = z / a``."""
    return _read_csv(DATA / "martin_moyce_1952_front_n2_2.csv")


def martin_moyce_height() -> np.ndarray:
    """Martin & Moyce (1952) Table 6, n^2 = 2: columns ``tau = t sqrt(g / a)``, ``H = eta / (2 a)``."""
    return _read_csv(DATA / "martin_moyce_1952_height_n2_2.csv")


def spread_deposit_2d(area: float, tau0: float, rho0: float, gravity: float) -> tuple[float, float]:
    """Half-length ``L`` and centre height ``H_f`` of a plane-strain yield-stress deposit in the
    spread regime (Roussel & Coussot 2005, J. Rheol. 49(3), the thin-layer limit).

    In a layer much wider than high the base shear stress is ``rho g h |dh/dx|``; at rest it
    is the yield stress everywhere, so ``h dh/dx = -tau0 / (rho g)`` and
    ``h(x) = sqrt(2 tau0 (L - |x|) / (rho g))``. The area per unit depth is
    ``A = 2 int_0^L h dx = (4/3) sqrt(2 tau0 / (rho g)) L^(3/2)``, which fixes ``L``, and
    ``H_f = h(0) = sqrt(2 tau0 L / (rho g))``.
    """
    a = tau0 / (rho0 * gravity)
    half_length = (0.75 * area / math.sqrt(2.0 * a)) ** (2.0 / 3.0)
    return half_length, math.sqrt(2.0 * a * half_length)
