"""Numbers derived from a scenario, computed in one place and reported with the run.

The sound speed follows Morris, Fox & Zhu (1997), section 2.4: the density variation
``delta = (U/c)^2`` stays below ``mach^2`` when::

    c^2 = max(U^2, nu U / L, |F| L) / mach^2

with velocity scale ``U``, length scale ``L``, body force per unit mass ``F`` and the
kinematic viscosity ``nu = eta(U/L) / rho0`` (the apparent viscosity at the flow's own
shear rate, so a yield-stress fluid is not charged its plateau viscosity here; the
viscous time-step limit uses the actual largest viscosity as the run goes).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from sphflow.engine.kernels import KERNELS
from sphflow.engine.rheology import LAWS, apparent_viscosity
from sphflow.spec import Scenario


@dataclass(frozen=True)
class Derived:
    """Derived parameters of a run (SI units)."""

    h: float  # kernel support radius [m]
    particle_mass_fluid: float  # [kg] in 3D, [kg/m] in 2D
    sound_speed: float  # [m/s]
    reference_speed: float  # U [m/s]
    reference_length: float  # L [m]
    reference_viscosity: float  # eta(U/L) [Pa s]
    law_id: int
    law_parameters: tuple[float, ...]
    kernel_id: int
    kernel_sigma: float  # sigma_d / h^d
    kernel_gradient_sigma: float  # sigma_d / h^(d+2)

    def as_attributes(self) -> dict[str, float]:
        """Scalars worth putting in the trajectory's attributes."""
        out = {k: v for k, v in asdict(self).items() if isinstance(v, float)}
        return {f"derived_{k}": v for k, v in out.items()}


def _fluid_extent(s: Scenario) -> float:
    return max(max(hi - lo for lo, hi in zip(b.lo, b.hi)) for b in s.fluid)


def _prescribed_speed(s: Scenario) -> float:
    speeds = [0.0]
    for b in list(s.fluid) + list(s.walls):
        if b.velocity is not None:
            speeds.append(float(np.linalg.norm(b.velocity)))
    return max(speeds)


def derive(s: Scenario) -> Derived:
    """Compute ``h``, particle mass, sound speed and the compiled-code parameters."""
    num = s.numerics
    h = num.h_over_dx * s.dx
    rho0 = s.material.rho0
    rheo = s.material.rheology
    law = LAWS[rheo.model]
    params = np.array(rheo.law_parameters(), dtype=np.float64)
    g = float(np.linalg.norm(s.body_force()))

    length = num.reference_length if num.reference_length is not None else _fluid_extent(s)
    if num.reference_speed is not None:
        speed = num.reference_speed
    else:
        speed = max(_prescribed_speed(s), math.sqrt(2.0 * g * length))
    speed = max(speed, 1e-12)
    eta_ref = float(apparent_viscosity(law.law_id, params, speed / length))
    if num.sound_speed is not None:
        c = num.sound_speed
    else:
        nu = eta_ref / rho0
        c = math.sqrt(max(speed * speed, nu * speed / length, g * length)) / num.mach
    kernel = KERNELS[num.kernel]
    return Derived(
        h=h,
        particle_mass_fluid=rho0 * s.dx**s.dim,
        sound_speed=c,
        reference_speed=speed,
        reference_length=length,
        reference_viscosity=eta_ref,
        law_id=law.law_id,
        law_parameters=tuple(float(p) for p in params),
        kernel_id=kernel.kid,
        kernel_sigma=kernel.normalisation(s.dim, h),
        kernel_gradient_sigma=kernel.gradient_normalisation(s.dim, h),
    )
