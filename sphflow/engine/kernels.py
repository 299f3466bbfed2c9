"""Smoothing kernels, all written with compact support radius ``h``.

sphflow follows the seed paper's convention: ``h`` is the radius at which the kernel
vanishes, for every kernel, so ``h/dx`` fixes the neighbour count whatever the kernel
(the usual spline and Wendland formulas use a support of ``2 h_std``; here
``h = 2 h_std``). With ``q = r / h``::

    W(r, h)      = sigma_d / h**d * f(q)            (q <= 1, zero beyond)
    grad_i W_ij  = sigma_d / h**(d + 2) * g(q) * r_ij,      g(q) = f'(q) / q

so the gradient needs no division by ``r`` and is finite at ``r = 0``.

Kernels:

* ``sextic``: the seed's ``(1 - q^2)^3`` (Paiva et al.; Mueller's poly6), with
  ``sigma_1 = 35/32``, ``sigma_2 = 4/pi``, ``sigma_3 = 315/(64 pi)``. Its gradient
  vanishes at ``r -> 0``, which lets particles pair up under compression.
* ``wendland_c2``: Wendland (1995) C2, ``(1 - q)^4 (1 + 4 q)`` in 2D and 3D and
  ``(1 - q)^3 (1 + 3 q)`` in 1D (Dehnen & Aly 2012, table 1).
* ``cubic_spline``: Monaghan & Lattanzio (1985) M4 B-spline, written on ``s = 2 q``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ._jit import jit

SEXTIC = 0
WENDLAND_C2 = 1
CUBIC_SPLINE = 2


@dataclass(frozen=True)
class Kernel:
    """A registered kernel: its integer id in compiled code and ``sigma_d`` per dimension."""

    name: str
    kid: int
    sigma: tuple[float, float, float]  # normalisation for d = 1, 2, 3 at h = 1

    def normalisation(self, dim: int, h: float) -> float:
        """``sigma_d / h**d``: the factor in front of ``f(q)``."""
        return self.sigma[dim - 1] / h**dim

    def gradient_normalisation(self, dim: int, h: float) -> float:
        """``sigma_d / h**(d + 2)``: the factor in front of ``g(q) * r_ij``."""
        return self.sigma[dim - 1] / h ** (dim + 2)


KERNELS: dict[str, Kernel] = {
    "sextic": Kernel("sextic", SEXTIC, (35.0 / 32.0, 4.0 / math.pi, 315.0 / (64.0 * math.pi))),
    "wendland_c2": Kernel("wendland_c2", WENDLAND_C2, (5.0 / 4.0, 7.0 / math.pi, 21.0 / (2.0 * math.pi))),
    "cubic_spline": Kernel(
        "cubic_spline", CUBIC_SPLINE, (4.0 / 3.0, 40.0 / (7.0 * math.pi), 8.0 / math.pi)
    ),
}


@jit
def kernel_shape(kid, dim, q):
    """``f(q)``, the kernel shape on ``q = r/h`` (zero for ``q >= 1``)."""
    if q >= 1.0:
        return 0.0
    if kid == SEXTIC:
        a = 1.0 - q * q
        return a * a * a
    if kid == WENDLAND_C2:
        a = 1.0 - q
        if dim == 1:
            return a * a * a * (1.0 + 3.0 * q)
        return a * a * a * a * (1.0 + 4.0 * q)
    # cubic spline on s = 2q in [0, 2)
    s = 2.0 * q
    if s < 1.0:
        return 1.0 - 1.5 * s * s + 0.75 * s * s * s
    b = 2.0 - s
    return 0.25 * b * b * b


@jit
def kernel_gradient_shape(kid, dim, q):
    """``g(q) = f'(q) / q``, finite at ``q = 0`` (zero for ``q >= 1``)."""
    if q >= 1.0:
        return 0.0
    if kid == SEXTIC:
        a = 1.0 - q * q
        return -6.0 * a * a
    if kid == WENDLAND_C2:
        a = 1.0 - q
        if dim == 1:
            return -12.0 * a * a
        return -20.0 * a * a * a
    s = 2.0 * q
    if s < 1.0:
        # d/dq [1 - 1.5 s^2 + 0.75 s^3] = -12 q + 18 q^2
        return -12.0 + 18.0 * q
    b = 2.0 - s
    # d/dq [0.25 (2 - 2q)^3] = -1.5 (2 - 2q)^2 ; q >= 0.5 here
    return -1.5 * b * b / q


def kernel_value(name: str, dim: int, r: np.ndarray, h: float) -> np.ndarray:
    """``W(r, h)`` for an array of distances (a NumPy convenience for tests and analysis)."""
    k = KERNELS[name]
    q = np.asarray(r, dtype=np.float64) / h
    f = np.array([kernel_shape(k.kid, dim, float(qq)) for qq in q.ravel()]).reshape(q.shape)
    return k.normalisation(dim, h) * f


def kernel_gradient(name: str, dim: int, r_vec: np.ndarray, h: float) -> np.ndarray:
    """``grad_i W`` for displacement vectors ``r_vec = x_i - x_j`` of shape (n, dim)."""
    k = KERNELS[name]
    r_vec = np.asarray(r_vec, dtype=np.float64)
    q = np.linalg.norm(r_vec, axis=-1) / h
    g = np.array([kernel_gradient_shape(k.kid, dim, float(qq)) for qq in q.ravel()]).reshape(q.shape)
    return k.gradient_normalisation(dim, h) * g[..., None] * r_vec


@functools.lru_cache(maxsize=256)
def explicit_viscous_bound(name: str, dim: int, h_over_dx: float, scheme: str = "morris_full") -> float:
    """The largest stable ``viscous_dt_factor`` of the explicit viscous step on the square
    lattice (``dt = factor h^2 rho0 / eta``; ``h`` the support radius).

    For a Fourier mode ``v = a exp(i k . x)`` on the lattice the viscous terms decay at
    the rate ``(eta / rho) s(k)`` with, over the lattice offsets ``r`` within ``h``
    (``F(r) = r . grad W / r^2 < 0``, ``V = dx^d``)::

        morris:         s = 2 S,              S(k) = sum V |F| (1 - cos k.r)
        morris_full:    s = 2 S + |g|^2       g(k) = sum V F r sin(k.r)  (compressive modes, a || g)
        stress_tensor:  s = 2 |g|^2

    The velocity is stepped by forward Euler in the viscous terms (the kick-drift-kick
    takes them at the half-step velocity), stable for ``dt (eta / rho) max s <= 2``, so the
    bound is ``2 / (h^2 max_k s)``, the maximum taken over 17 points per axis of the
    Brillouin zone (the largest is at its edge for the Morris terms). Wendland C2 at
    h = 3 dx: 0.077 (2D), 0.073 (3D).
    """
    h = float(h_over_dx)  # in units of dx
    offsets, f = _lattice_pairs(name, dim, h)
    ks = np.linspace(0.0, math.pi, 17)
    waves = np.stack(np.meshgrid(*([ks] * dim), indexing="ij"), axis=-1).reshape(-1, dim)
    phase = waves @ offsets.T  # (waves, offsets)
    s_morris = (np.abs(f) * (1.0 - np.cos(phase))).sum(axis=1)
    g = (f * np.sin(phase)) @ offsets
    g2 = np.einsum("ij,ij->i", g, g)
    rate = {"morris": 2.0 * s_morris, "morris_full": 2.0 * s_morris + g2, "stress_tensor": 2.0 * g2}[scheme]
    return float(2.0 / (h * h * rate.max()))


def morris_stiffness_ratio(name: str, dim: int, h_over_dx: float) -> float:
    """``max_k S(k) / sum V |F|`` on the lattice (see :func:`explicit_viscous_bound`): the
    largest eigenvalue of the Morris operator over its diagonal (Wendland C2 at h = 3 dx:
    about 1.3; Gershgorin's bound is 2)."""
    bound = explicit_viscous_bound(name, dim, h_over_dx, "morris")  # 1 / (h^2 max S), h in dx
    h = float(h_over_dx)
    diag = np.abs(_lattice_pairs(name, dim, h)[1]).sum()
    return float(1.0 / (h * h * bound) / diag)


def _lattice_pairs(name: str, dim: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The square lattice's offsets within ``h`` of a site (units of dx) and their
    ``F = sigma g(q)`` (``grad W = F r``)."""
    kernel = KERNELS[name]
    reach = int(math.ceil(h)) + 1
    axes = np.arange(-reach, reach + 1, dtype=float)
    offsets = np.stack(np.meshgrid(*([axes] * dim), indexing="ij"), axis=-1).reshape(-1, dim)
    r2 = np.einsum("ij,ij->i", offsets, offsets)
    offsets = offsets[(r2 > 0) & (r2 < h * h)]
    q = np.sqrt(np.einsum("ij,ij->i", offsets, offsets)) / h
    f = kernel.gradient_normalisation(dim, h) * np.array([kernel_gradient_shape(kernel.kid, dim, x) for x in q])
    return offsets, f
