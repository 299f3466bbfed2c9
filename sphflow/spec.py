"""The scenario spec: one pydantic model, the single source of truth for engine, CLI and API.

Every quantity is SI; every field's description names its unit and bounds. A spec that
fails validation raises :class:`pydantic.ValidationError` whose entries name the field
(``loc``) and the reason (``msg``).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sphflow.fields import OUTPUT_FIELDS
from sphflow.engine.kernels import KERNELS, explicit_viscous_bound

Vector = list[float]

# strict: a string is no number ("1e-4" for t_end is refused, naming t_end)
_STRICT = ConfigDict(extra="forbid", validate_assignment=False, strict=True)

FIELDS = tuple(OUTPUT_FIELDS)
"""Per-frame fields a trajectory may hold besides the positions (always written);
``temperature`` only in runs with the heat model (:data:`sphflow.fields.OUTPUT_FIELDS`)."""


def plain_python(value):
    """``value`` with tuples as lists and NumPy arrays and scalars as Python ones, through
    dicts and lists: the spec is strict (a string is no number), and these are what a
    library caller naturally passes for lists and numbers."""
    if isinstance(value, dict):
        return {k: plain_python(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_python(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain_python(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


class SpecError(ValueError):
    """A check across fields failed; ``loc`` is the path of the field it names (pydantic puts
    such errors on the model, and the service adds ``loc`` so the answer names the field)."""

    def __init__(self, loc: tuple, msg: str):
        super().__init__(msg)
        self.loc = loc


def _finite(values: list[float], what: str, bound: float = 1e6, loc: tuple | None = None) -> list[float]:
    for v in values:
        if not math.isfinite(v) or abs(v) > bound:
            msg = f"{what} must be finite numbers of magnitude at most {bound:g}, got {v}"
            raise SpecError(loc, msg) if loc else ValueError(msg)
    return values


def _check_corners(lo: list[float], hi: list[float]) -> None:
    _finite(lo, "lo")
    _finite(hi, "hi")
    if len(lo) != len(hi):
        raise ValueError("lo and hi must have the same length")
    for a, (l, u) in enumerate(zip(lo, hi)):
        if not u > l:
            raise ValueError(f"hi[{a}] = {u} must be greater than lo[{a}] = {l}")


class Box(BaseModel):
    """A box ``[lo, hi]`` filled with particles on a square lattice, optionally tilted.

    ``tilt`` rotates the box (and its lattice) rigidly about its ``lo`` corner in the plane
    of the first and the vertical (last) axis, counter-clockwise seen with the first axis
    to the right and the vertical up: ``x = lo + R (x_local - lo)``, so ``hi - lo`` are the
    box's own extents. A negative tilt makes a slope that falls towards +x.
    """

    model_config = _STRICT

    lo: Vector = Field(description="Lower corner [m], one number per dimension, within +-1e6.", min_length=2, max_length=3)
    hi: Vector = Field(description="Upper corner [m], one number per dimension; hi > lo on every axis.", min_length=2, max_length=3)
    tilt: float = Field(
        default=0.0, ge=-90.0, le=90.0,
        description="Rotation about lo [degrees], [-90, 90], in the plane of the first and the vertical axis "
        "(counter-clockwise); hi - lo are the box's own extents.",
    )

    @model_validator(mode="after")
    def _ordered(self):
        _check_corners(self.lo, self.hi)
        return self

    def rotation(self, dim: int) -> np.ndarray:
        """The 3x3 rotation matrix of the tilt (identity when untilted)."""
        r = np.eye(3)
        if self.tilt != 0.0:
            a = math.radians(self.tilt)
            up = dim - 1
            c, s = math.cos(a), math.sin(a)
            r[0, 0], r[0, up], r[up, 0], r[up, up] = c, -s, s, c
        return r

    def to_local(self, pts: np.ndarray, dim: int) -> np.ndarray:
        """Points (n, 3) in the untilted frame of the box (the inverse of the tilt about lo)."""
        lo = np.zeros(3)
        lo[:dim] = self.lo
        return (pts - lo) @ self.rotation(dim) + lo

    def from_local(self, pts: np.ndarray, dim: int) -> np.ndarray:
        lo = np.zeros(3)
        lo[:dim] = self.lo
        return (pts - lo) @ self.rotation(dim).T + lo

    def corners(self, dim: int) -> np.ndarray:
        """The box's 2^dim corners in the domain's frame, (2^dim, dim)."""
        grid = np.meshgrid(*[[self.lo[a], self.hi[a]] for a in range(dim)], indexing="ij")
        pts = np.zeros((2**dim, 3))
        for a in range(dim):
            pts[:, a] = grid[a].ravel()
        return self.from_local(pts, dim)[:, :dim]


class FluidBlock(Box):
    """A box of fluid particles, cell-centred on the lattice of spacing ``dx``.

    ``shape`` keeps the lattice sites inside the box (``box``), inside the cylinder
    inscribed in it with its axis along the last (vertical) axis (``cylinder``; in 2D the
    box itself), inside the inscribed ellipsoid (``ellipsoid``), or inside a closed
    surface mesh (``mesh``, 3D: an STL or OBJ file scaled uniformly to fit the box and
    centred in it, resting on its floor).
    """

    shape: Literal["box", "cylinder", "ellipsoid", "mesh"] = Field(
        default="box", description="[-] Shape inscribed in the box that the particles fill: box, cylinder, ellipsoid, mesh."
    )
    mesh: str | None = Field(
        default=None, max_length=4096,
        description="[-] Path of a closed surface mesh (.stl or .obj) for shape 'mesh' (3D only).",
    )
    temperature: float | None = Field(
        default=None, gt=0.0, le=1e5,
        description="Initial temperature [K], (0, 1e5] (default heat.initial_temperature); needs the heat model.",
    )

    @model_validator(mode="after")
    def _mesh_given(self):
        if self.shape == "mesh" and not self.mesh:
            raise ValueError("shape 'mesh' needs the mesh file's path in 'mesh'")
        if self.mesh and self.shape != "mesh":
            raise ValueError(f"'mesh' is given but shape is {self.shape!r}; set shape to 'mesh'")
        return self

    velocity: Vector | None = Field(
        default=None, description="Initial velocity [m/s], one number per dimension, each within +-1e4 (default at rest)."
    )
    hydrostatic: bool = Field(
        default=True,
        description="[-] Start with the hydrostatic pressure rho0 |g| (depth below the block's top) "
        "along the body force (components along periodic axes ignored), density from the EOS.",
    )


class WallBlock(Box):
    """A box of boundary particles; it translates rigidly with a prescribed velocity.

    With the heat model a wall either holds a fixed ``temperature`` (a hot plate: its
    particles conduct heat to the fluid) or, without one, is adiabatic (no heat flux).
    """

    velocity: Vector | None = Field(
        default=None, description="Prescribed wall velocity [m/s] from t = 0, one number per dimension, each within +-1e4 (default fixed)."
    )
    temperature: float | None = Field(
        default=None, gt=0.0, le=1e5,
        description="Fixed wall temperature [K], (0, 1e5]; default adiabatic. Needs the heat model.",
    )


class Domain(BaseModel):
    """The simulation box. Particles leaving it along a non-periodic axis stop the run."""

    model_config = _STRICT

    lo: Vector = Field(description="Lower corner [m], coordinates within +-1e6.", min_length=2, max_length=3)
    hi: Vector = Field(description="Upper corner [m], coordinates within +-1e6; hi > lo on every axis.", min_length=2, max_length=3)
    periodic: list[bool] | None = Field(
        default=None, description="[-] Periodic flag per axis (default none). A periodic axis must be at least 3 h long."
    )

    @model_validator(mode="after")
    def _ordered(self):
        _check_corners(self.lo, self.hi)
        if self.periodic is not None and len(self.periodic) != len(self.lo):
            raise ValueError("periodic must have one flag per axis")
        return self


# ---------------------------------------------------------------------------- rheology


class _Law(BaseModel):
    """A viscosity law of the rheology union."""

    def yield_stress(self) -> float | None:
        """The law's yield stress [Pa], or None for a law without one."""
        return None


class Newtonian(_Law):
    """Constant dynamic viscosity."""

    model_config = _STRICT

    model: Literal["newtonian"] = "newtonian"
    viscosity: float = Field(ge=0.0, le=1e12, description="Dynamic viscosity [Pa s], 0 to 1e12.")

    def law_parameters(self) -> list[float]:
        return [self.viscosity]


class MendesDutra(_Law):
    """Mendes & Dutra (2004) viscoplastic law, in dimensional or jump-number form.

    Give either ``tau0, K, n, eta0`` (dimensional), or ``J, n`` with the scales: either
    ``tau0`` and ``K`` (the scales follow from them) or ``shear_rate_scale`` and
    ``viscosity_scale``. Both forms are converted to ``(tau0, K, n, eta0)`` here.
    """

    model_config = _STRICT

    model: Literal["mendes_dutra"] = "mendes_dutra"
    n: float = Field(gt=0.0, le=2.0, description="Power-law index [-], in (0, 2]; the seed uses 0.5.")
    tau0: float | None = Field(default=None, gt=0.0, le=1e9, description="Yield stress [Pa], (0, 1e9].")
    K: float | None = Field(default=None, gt=0.0, le=1e9, description="Consistency index [Pa s^n], (0, 1e9].")
    eta0: float | None = Field(default=None, gt=0.0, le=1e12, description="Plateau (zero-shear) viscosity [Pa s], (0, 1e12].")
    J: float | None = Field(
        default=None, ge=0.0, le=1e9,
        description="Jump number J = (eta0/tau0)(tau0/K)^(1/n) - 1 [-], [0, 1e9]; replaces eta0.",
    )
    shear_rate_scale: float | None = Field(
        default=None, gt=0.0, le=1e9, description="Shear-rate scale (tau0/K)^(1/n) [1/s] of the J form, (0, 1e9]."
    )
    viscosity_scale: float | None = Field(
        default=None, gt=0.0, le=1e12, description="Viscosity scale tau0/(shear-rate scale) [Pa s] of the J form, (0, 1e12]."
    )

    @model_validator(mode="after")
    def _one_form(self):
        scales = (self.shear_rate_scale is not None, self.viscosity_scale is not None)
        if self.J is None:
            missing = [k for k in ("tau0", "K", "eta0") if getattr(self, k) is None]
            if missing:
                raise ValueError(
                    f"dimensional form needs tau0, K and eta0 (missing: {', '.join(missing)}); "
                    "or give J with its scales"
                )
            if any(scales):
                raise ValueError("shear_rate_scale and viscosity_scale belong to the J form; give J instead of eta0")
            return self
        if self.eta0 is not None:
            raise ValueError("give either eta0 or J, not both")
        if all(scales):
            if self.tau0 is not None or self.K is not None:
                raise ValueError("with shear_rate_scale and viscosity_scale, leave tau0 and K out")
        elif any(scales):
            raise ValueError("the J form needs both shear_rate_scale and viscosity_scale (or tau0 and K)")
        elif self.tau0 is None or self.K is None:
            raise ValueError("the J form needs its scales: tau0 and K, or shear_rate_scale and viscosity_scale")
        return self

    def dimensional(self) -> tuple[float, float, float, float]:
        """``(tau0, K, n, eta0)`` whichever form was given."""
        if self.J is None:
            return self.tau0, self.K, self.n, self.eta0
        if self.shear_rate_scale is not None:
            gamma_s, eta_s = self.shear_rate_scale, self.viscosity_scale
            tau0 = eta_s * gamma_s
            k = tau0 / gamma_s**self.n
        else:
            tau0, k = self.tau0, self.K
            gamma_s = (tau0 / k) ** (1.0 / self.n)
            eta_s = tau0 / gamma_s
        return tau0, k, self.n, (self.J + 1.0) * eta_s

    def jump_number(self) -> float:
        tau0, k, n, eta0 = self.dimensional()
        return eta0 / tau0 * (tau0 / k) ** (1.0 / n) - 1.0

    def law_parameters(self) -> list[float]:
        return list(self.dimensional())

    def yield_stress(self) -> float:
        return float(self.dimensional()[0])


class Bingham(_Law):
    """Bingham plastic, Papanastasiou (1987) regularisation: ``mu_p + tau0 (1 - exp(-m g)) / g``."""

    model_config = _STRICT

    model: Literal["bingham"] = "bingham"
    tau0: float = Field(ge=0.0, le=1e9, description="Yield stress [Pa], [0, 1e9].")
    plastic_viscosity: float = Field(gt=0.0, le=1e12, description="Plastic viscosity mu_p [Pa s], (0, 1e12].")
    m: float = Field(
        default=1000.0, gt=0.0, le=1e9,
        description="Regularisation time [s], (0, 1e9]: the viscosity at rest is mu_p + tau0 m; larger is closer to ideal Bingham.",
    )

    def law_parameters(self) -> list[float]:
        return [self.tau0, self.plastic_viscosity, self.m]

    def yield_stress(self) -> float:
        return float(self.tau0)


class HerschelBulkley(_Law):
    """Herschel-Bulkley, regularised: ``tau0 (1 - exp(-m g)) / g + K max(g, 1/m)^(n-1)``."""

    model_config = _STRICT

    model: Literal["herschel_bulkley"] = "herschel_bulkley"
    tau0: float = Field(ge=0.0, le=1e9, description="Yield stress [Pa], [0, 1e9].")
    K: float = Field(gt=0.0, le=1e9, description="Consistency index [Pa s^n], (0, 1e9].")
    n: float = Field(gt=0.0, le=2.0, description="Power-law index [-], (0, 2].")
    m: float = Field(
        default=1000.0, gt=0.0, le=1e9,
        description="Regularisation time [s], (0, 1e9]: below shear rate 1/m the law is held finite "
        "(viscosity at rest tau0 m + K m^(1-n)).",
    )

    def law_parameters(self) -> list[float]:
        return [self.tau0, self.K, self.n, self.m]

    def yield_stress(self) -> float:
        return float(self.tau0)


class PowerLaw(_Law):
    """Ostwald-de Waele power law ``K g^(n-1)`` between viscosity bounds."""

    model_config = _STRICT

    model: Literal["power_law"] = "power_law"
    K: float = Field(gt=0.0, le=1e9, description="Consistency index [Pa s^n], (0, 1e9].")
    n: float = Field(gt=0.0, le=2.0, description="Power-law index [-], (0, 2].")
    eta_min: float = Field(default=1e-6, ge=0.0, le=1e12, description="Lower viscosity bound [Pa s], [0, 1e12].")
    eta_max: float = Field(default=1e6, gt=0.0, le=1e12, description="Upper viscosity bound [Pa s], (0, 1e12]; sets the viscosity at rest for n < 1.")

    @model_validator(mode="after")
    def _bounds(self):
        if not self.eta_min < self.eta_max:
            raise ValueError(f"eta_min ({self.eta_min}) must be below eta_max ({self.eta_max})")
        return self

    def law_parameters(self) -> list[float]:
        return [self.K, self.n, self.eta_min, self.eta_max]


class _ShearThinning(_Law):
    model_config = _STRICT

    eta0: float = Field(gt=0.0, le=1e12, description="Zero-shear viscosity [Pa s], (0, 1e12].")
    eta_inf: float = Field(default=0.0, ge=0.0, le=1e12, description="Infinite-shear viscosity [Pa s], [0, eta0].")
    time_constant: float = Field(gt=0.0, le=1e9, description="Time constant lambda [s], (0, 1e9].")

    @model_validator(mode="after")
    def _ordered_viscosities(self):
        if self.eta_inf > self.eta0:
            raise ValueError(f"eta_inf ({self.eta_inf}) must not exceed eta0 ({self.eta0})")
        return self


class Cross(_ShearThinning):
    """Cross (1965): ``eta_inf + (eta0 - eta_inf) / (1 + (lambda g)^m)``."""

    model: Literal["cross"] = "cross"
    m: float = Field(
        default=1.0, gt=0.0, le=1.0, description="Rate exponent [-], (0, 1] (above 1 the stress can fall with shear rate)."
    )

    def law_parameters(self) -> list[float]:
        return [self.eta0, self.eta_inf, self.time_constant, self.m]


class Carreau(_ShearThinning):
    """Carreau (1972): ``eta_inf + (eta0 - eta_inf)(1 + (lambda g)^2)^((n-1)/2)``."""

    model: Literal["carreau"] = "carreau"
    n: float = Field(ge=0.0, le=1.0, description="Power-law index [-], [0, 1].")

    def law_parameters(self) -> list[float]:
        return [self.eta0, self.eta_inf, self.time_constant, self.n]


Rheology = Annotated[
    Union[Newtonian, MendesDutra, Bingham, HerschelBulkley, PowerLaw, Cross, Carreau],
    Field(discriminator="model"),
]


class JumpRamp(BaseModel):
    """Melting: the Mendes-Dutra jump number falls linearly with temperature, clamped::

        J(T) = J_solid                                             T <= T_solid
        J(T) = J_solid + (J_liquid - J_solid) (T - T_solid) / (T_liquid - T_solid)
        J(T) = J_liquid                                            T >= T_liquid

    The seed prints the interpolation with its sign slipped (J then grows on heating, the
    material stiffening as it melts); this is the physically sensible form. The plateau
    viscosity follows as ``eta0(T) = (J(T) + 1) eta_s`` with the law's viscosity scale
    ``eta_s = tau0 / (tau0/K)^(1/n)``; ``tau0``, ``K`` and ``n`` stay fixed, and the law's
    own ``J`` (or ``eta0``) is replaced.
    """

    model_config = _STRICT

    model: Literal["jump_ramp"] = "jump_ramp"
    J_solid: float = Field(ge=0.0, le=1e9, description="Jump number of the solid [-], [0, 1e9], at and below T_solid.")
    J_liquid: float = Field(ge=0.0, le=1e9, description="Jump number of the melt [-], [0, J_solid], at and above T_liquid.")
    T_solid: float = Field(gt=0.0, le=1e5, description="Solidus temperature [K], (0, 1e5].")
    T_liquid: float = Field(gt=0.0, le=1e5, description="Liquidus temperature [K], above T_solid.")

    @model_validator(mode="after")
    def _ordered(self):
        if not self.T_liquid > self.T_solid:
            raise ValueError(f"T_liquid ({self.T_liquid} K) must be above T_solid ({self.T_solid} K)")
        if self.J_liquid > self.J_solid:
            raise ValueError(f"J_liquid ({self.J_liquid}) must not exceed J_solid ({self.J_solid}): melting softens")
        return self


class Arrhenius(BaseModel):
    """Arrhenius plateau viscosity: ``eta0(T) = eta0 exp(T_a (1/T - 1/T_ref))``.

    ``T_a = E_a / R`` is the activation temperature. It scales the plateau viscosity of a
    Mendes-Dutra law (``eta0``, so ``J + 1`` scales alike) or a Newtonian viscosity.
    """

    model_config = _STRICT

    model: Literal["arrhenius"] = "arrhenius"
    activation_temperature: float = Field(
        ge=0.0, le=1e6, description="E_a / R [K], [0, 1e6]: the viscosity falls by e when 1/T drops by 1/T_a."
    )
    reference_temperature: float = Field(gt=0.0, le=1e5, description="Temperature where eta0 is the law's own [K], (0, 1e5].")


ThermalRheology = Annotated[Union[JumpRamp, Arrhenius], Field(discriminator="model")]


class Material(BaseModel):
    """The fluid's reference density, its viscosity law and how the law depends on temperature."""

    model_config = _STRICT

    rho0: float = Field(default=1000.0, gt=0.0, le=1e5, description="Reference density [kg/m3], (0, 1e5].")
    rheology: Rheology = Field(
        default_factory=lambda: Newtonian(viscosity=1e-3),
        description="Viscosity law, tagged by 'model': newtonian, mendes_dutra, bingham, herschel_bulkley, "
        "power_law, cross, carreau.",
    )
    thermal: ThermalRheology | None = Field(
        default=None,
        description="Temperature dependence of the law, tagged by 'model': jump_ramp (Mendes-Dutra J between "
        "J_solid and J_liquid) or arrhenius (plateau viscosity); needs the heat model. Default: none.",
    )

    @model_validator(mode="after")
    def _thermal_law(self):
        if self.thermal is None:
            return self
        model = self.rheology.model
        if self.thermal.model == "jump_ramp" and model != "mendes_dutra":
            raise ValueError(f"thermal 'jump_ramp' sets the Mendes-Dutra jump number; rheology is {model!r}")
        if self.thermal.model == "arrhenius" and model not in ("mendes_dutra", "newtonian"):
            raise ValueError(f"thermal 'arrhenius' scales a mendes_dutra or newtonian viscosity; rheology is {model!r}")
        return self


class Heat(BaseModel):
    """Heat conduction in the fluid (the heat model is on when the scenario has one).

    ``rho c_p dT/dt = div(k grad T)`` by the Brookshaw (1985) / Cleary & Monaghan (1999)
    SPH Laplacian, plus exchange with the ambient at the free surface,
    ``q = ambient_exchange (T_ambient - T)`` per unit area.
    """

    model_config = _STRICT

    conductivity: float = Field(gt=0.0, le=1e6, description="Thermal conductivity k [W/(m K)], (0, 1e6].")
    heat_capacity: float = Field(gt=0.0, le=1e8, description="Specific heat capacity c_p [J/(kg K)], (0, 1e8].")
    initial_temperature: float = Field(
        gt=0.0, le=1e5, description="Initial temperature of fluid blocks without their own [K], (0, 1e5]."
    )
    ambient_temperature: float | None = Field(
        default=None, gt=0.0, le=1e5, description="Temperature of the surroundings [K], (0, 1e5]; needed with ambient_exchange."
    )
    ambient_exchange: float = Field(
        default=0.0, ge=0.0, le=1e8,
        description="Heat transfer coefficient to the surroundings at the free surface [W/(m2 K)], [0, 1e8]; 0: insulated.",
    )

    @model_validator(mode="after")
    def _ambient(self):
        if self.ambient_exchange > 0.0 and self.ambient_temperature is None:
            raise ValueError("ambient_exchange needs ambient_temperature")
        return self

    def diffusivity(self, rho0: float) -> float:
        """Thermal diffusivity ``k / (rho0 c_p)`` [m2/s]."""
        return self.conductivity / (rho0 * self.heat_capacity)


# ---------------------------------------------------------------------------- numerics


#: fields and values taken out (measured never the best choice: docs/numerics.md, "Removed options"):
#: name -> (the value every run now takes, or None where the field is gone with its solver; what replaced it)
REMOVED_FIELDS = {
    "implicit_crossover": (None, "viscosity_solver = 'auto' now chooses per run (docs/numerics.md)"),
    "pressure_density": (None, "it applied to the removed 'iisph' / 'dfsph' solvers; 'isph' holds the continuity density"),
    "wall_pressure_mirror": (None, "it applied to the removed 'iisph' / 'dfsph' solvers; 'isph' takes the Neumann mirror"),
    "pressure_warm_start": (1.0, "the solvers start from the previous step's whole pressure"),
    "pressure_relaxation": (None, "it was the removed Jacobi solver's relaxation; 'isph' solves by conjugate gradients"),
    "wall_gradient": ("sum", "wall rows take the kernel sum ('fit' measured no case better)"),
    "nested_viscosity": ("capped", "the nested term's viscosity is capped by the Morris pairs ('particle' blew up an implicit slump)"),
    "wall_artificial_viscosity": ("wall", "fluid-wall pairs see the wall's own velocity (the others measured worse, or the jet left the tank)"),
}
REMOVED_VALUES = {
    ("pressure_solver", "iisph"): "'iisph' was removed (a tank at rest did not stay at rest); take 'isph' or 'auto'",
    ("pressure_solver", "dfsph"): "'dfsph' was removed (it blew up at a/10, a/20 and a/40); take 'isph' or 'auto'",
}

#: the seed paper's own configuration (numerics.preset = "seed"): sextic kernel, the divergence of the
#: stress tensor, explicit viscous step, WCSPH with the Morris equation of state
SEED_NUMERICS = {"kernel": "sextic", "viscous_scheme": "stress_tensor", "viscosity_solver": "explicit",
                 "pressure": {"solver": "wcsph"}}


class _PressureMethod(BaseModel):
    """A pressure solver and the settings that apply to it (the ``pressure`` union of Numerics)."""

    model_config = _STRICT


class AutoPressure(_PressureMethod):
    """The solver chosen per run from what the scenario is (:func:`sphflow.numerics.choose`)."""

    solver: Literal["auto"] = "auto"


class WCSPHPressure(_PressureMethod):
    """Weakly compressible: the Morris equation of state p = c^2 (rho - rho0), the step under the sound limit."""

    solver: Literal["wcsph"] = "wcsph"


class ISPHPressure(_PressureMethod):
    """A projection: the compact pressure Laplacian (Cummins & Rudman 1999) by conjugate gradients,
    p = 0 on the free surface, the walls' Neumann mirror (sphflow.engine.pressure_solver)."""

    solver: Literal["isph"] = "isph"
    courant: float = Field(default=0.1, gt=0.0, le=0.5, description="Courant factor [-], (0, 0.5]: dt <= courant h / |v|max.")
    tolerance: float = Field(
        default=1e-3, gt=0.0, le=0.1, description="Mean density error the solve leaves, per Courant step [-], (0, 0.1].",
    )
    max_error: float = Field(
        default=0.01, gt=0.0, le=1.0, description="Largest density error the solve leaves, per Courant step [-], (0, 1].",
    )
    max_iterations: int = Field(default=100, ge=2, le=100_000, description="Conjugate-gradient iterations per step [-], 2 to 1e5.")
    free_surface_density: float = Field(
        default=0.9, gt=0.0, lt=1.0,
        description="A particle whose kernel sum is below this share of the full lattice's is on the free surface [-], (0, 1).",
    )
    clamp: bool = Field(default=True, description="Clamp the pressure at 0 (no tension) [-].")
    compression_relaxation: float = Field(
        default=0.1, gt=0.0, le=1.0, description="Share of the measured density error taken out per step [-], (0, 1]; near the free surface its excess only.",
    )


class ImplicitWCSPHPressure(_PressureMethod):
    """WCSPH's equation of state with the pressure's change over the step by backward Euler,
    solved inside the implicit viscous step; the step is set by the flow."""

    solver: Literal["implicit_wcsph"] = "implicit_wcsph"
    courant: float = Field(default=0.1, gt=0.0, le=0.5, description="Courant factor [-], (0, 0.5]: dt <= courant h / |v|max.")


PressureMethod = Annotated[
    Union[AutoPressure, WCSPHPressure, ISPHPressure, ImplicitWCSPHPressure],
    Field(discriminator="solver"),
]
PRESSURE_METHODS = {m.model_fields["solver"].default: m
                    for m in (AutoPressure, WCSPHPressure, ISPHPressure, ImplicitWCSPHPressure)}
#: the flat keys of earlier specs (and a shorthand for scenes and --set) -> the pressure union's
FLAT_PRESSURE_KEYS = {"pressure_solver": "solver", "courant": "courant", "pressure_tolerance": "tolerance",
                      "pressure_max_error": "max_error", "pressure_max_iterations": "max_iterations",
                      "free_surface_density": "free_surface_density", "pressure_clamp": "clamp",
                      "compression_relaxation": "compression_relaxation"}


def _fold_pressure(data: dict) -> dict:
    """The flat pressure keys folded into ``pressure`` (over what it holds); a setting the solver
    does not take is refused, naming it and the solvers that do."""
    flat = {FLAT_PRESSURE_KEYS[k]: data.pop(k) for k in list(data) if k in FLAT_PRESSURE_KEYS}
    given = data.get("pressure")
    if not flat and not isinstance(given, dict):
        return data
    pressure = dict(given) if isinstance(given, dict) else {}
    pressure.update(flat)
    solver = pressure.setdefault("solver", "auto")
    method = PRESSURE_METHODS.get(solver) if isinstance(solver, str) else None
    if method is not None:  # (an unknown solver is the union's own error, naming the tags)
        for key in pressure:
            if key in method.model_fields:
                continue
            takes = [name for name, m in PRESSURE_METHODS.items() if key in m.model_fields]
            if not takes:
                raise SpecError(("pressure", key), f"numerics.pressure.{key} is not a setting of any pressure solver")
            raise SpecError(("pressure", key), f"numerics.pressure.{key} applies to pressure solver "
                            f"{' / '.join(repr(n) for n in takes)}, not to {solver!r}: name the solver "
                            f"(pressure_solver = {takes[0]!r}) or leave the setting out")
    data["pressure"] = pressure
    return data


class Numerics(BaseModel):
    """Discretisation and time-stepping choices. Unset values and ``"auto"`` are resolved per run
    in one place (:func:`sphflow.numerics.resolve`) and recorded in the trajectory."""

    model_config = _STRICT

    @model_validator(mode="before")
    @classmethod
    def _removed_options(cls, data):
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for name, (kept, replaced_by) in REMOVED_FIELDS.items():
            if name not in data:
                continue
            if kept is not None and data[name] == kept:
                data.pop(name)  # an old spec naming what every run now does: nothing changes
                continue
            raise SpecError((name,), f"numerics.{name} was removed: {replaced_by}")
        nested = data.get("pressure")
        solver = data.get("pressure_solver", nested.get("solver") if isinstance(nested, dict) else None)
        for (name, value), msg in REMOVED_VALUES.items():
            if solver == value:
                raise SpecError((name,) if name in data else ("pressure", "solver"), f"numerics.{name}: {msg}")
        if data.get("preset") == "seed":
            for name, value in SEED_NUMERICS.items():
                data.setdefault(name, value)  # (a flat pressure_solver given beside folds over it)
        return _fold_pressure(data)

    @property
    def pressure_solver(self) -> str:
        """The pressure solver's name (``pressure.solver``)."""
        return self.pressure.solver

    preset: Literal["default", "seed"] = Field(
        default="default",
        description="[-] 'seed': the seed paper's configuration (sextic, stress_tensor, explicit, wcsph) for every field left unset.",
    )
    kernel: str = Field(default="wendland_c2", description="Smoothing kernel: wendland_c2 (default), sextic (the seed's), cubic_spline.")
    h_over_dx: float = Field(
        default=3.0, ge=1.5, le=6.0, description="Kernel support radius h over particle spacing [-], [1.5, 6]; h is where the kernel vanishes.",
    )
    sound_speed: float | None = Field(
        default=None, gt=0.0, le=1e5,
        description="Artificial sound speed c [m/s], (0, 1e5]; default from the Mach target and Morris et al. (1997) criteria.",
    )
    mach: float = Field(
        default=0.1, gt=0.0, le=0.5, description="Target Mach number [-], (0, 0.5]: c^2 = max(U^2, nu U/L, |F| L) / mach^2 unless sound_speed is set.",
    )
    reference_speed: float | None = Field(
        default=None, gt=0.0, le=1e4, description="Velocity scale U [m/s] of the sound speed; default sqrt(2 |g| L) or the largest prescribed speed."
    )
    reference_length: float | None = Field(
        default=None, gt=0.0, le=1e4, description="Length scale L [m] of the sound speed; default the largest fluid block extent."
    )
    cfl: float = Field(default=0.1, gt=0.0, le=0.5, description="Sound limit factor [-], (0, 0.5]: dt <= cfl h / (c + |v|max).")
    viscous_dt_factor: float = Field(
        default=0.04, gt=0.0, le=0.25,
        description="Explicit viscous limit factor [-], (0, 0.25]: dt <= factor h^2 rho0 / eta_max, at most the kernel's lattice bound.",
    )
    viscosity_solver: Literal["auto", "explicit", "implicit"] = Field(
        default="auto",
        description="Viscous step: explicit (viscous time limit), implicit (backward Euler by CG), or auto (by the run's stiffness).",
    )
    implicit_time_scheme: Literal["theta", "tr_bdf2"] | None = Field(
        default=None, description="Implicit viscous step: theta (one solve) or tr_bdf2 (two, second order); default tr_bdf2 for constant viscosity.",
    )
    implicit_theta: float | None = Field(
        default=None, ge=0.5, le=1.0,
        description="Implicit viscous step: smallest weight of the new velocity [-], [0.5, 1]; default 0.5 constant viscosity, 1 shear-dependent.",
    )
    implicit_tolerance: float = Field(
        default=1e-5, gt=0.0, le=1e-1, description="Implicit viscous step: CG residual (rms acceleration) over the force scale [-], (0, 0.1].",
    )
    implicit_time_tolerance: float | None = Field(
        default=None, gt=0.0, le=1.0,
        description="Implicit theta step: local time error per step, rms over the fluid, over the reference speed [-], (0, 1], 1: off; default 1e-5, 1e-4 with implicit_wcsph, off with isph (docs/numerics.md).",
    )
    implicit_max_iterations: int = Field(
        default=2000, ge=1, le=100_000, description="Implicit viscous step: conjugate-gradient iterations per solve [-], 1 to 1e5."
    )
    picard_iterations: int | None = Field(
        default=None, ge=1, le=100,
        description="Implicit viscous step: solves per step with eta updated between them [-], 1 to 100; default 2 with implicit_wcsph and a shear law, else 1.",
    )
    picard_tolerance: float = Field(
        default=1e-3, gt=0.0, le=1.0, description="Stop the Picard loop when eta changes by less than this, relatively [-], (0, 1]."
    )
    implicit_wall_passes: int | None = Field(
        default=None, ge=1, le=10,
        description="Implicit viscous step: solves per step with the walls' ghost velocities refitted between them [-], 1 to 10; default 2 with tr_bdf2, else 1.",
    )
    pressure: PressureMethod = Field(
        default_factory=AutoPressure,
        description="Pressure solver and its settings, tagged by 'solver': auto (by the flow), wcsph, isph, implicit_wcsph.",
    )
    force_dt_factor: float = Field(
        default=0.125, gt=0.0, le=0.5, description="Force limit factor [-], (0, 0.5]: dt <= factor sqrt(h / |a|max)."
    )
    viscous_scheme: Literal["morris_full", "morris", "stress_tensor"] = Field(
        default="morris_full",
        description="Viscous force: morris_full (div(eta D), default), morris (the Laplacian term alone), stress_tensor (the seed's div S).",
    )
    viscosity_mean: Literal["arithmetic", "harmonic", "geometric", "pair_shear_rate"] = Field(
        default="geometric",
        description="Pair viscosity of the Morris term: geometric (default), arithmetic, harmonic, pair_shear_rate (explicit only; yield-stress channels).",
    )
    kernel_correction: Literal["off", "gradient", "quadratic", "full"] = Field(
        default="off",
        description="Bonet & Lok kernel correction: off, gradient (velocity gradient only), quadratic (2D fit), full (also the viscous pairs).",
    )

    @field_validator("kernel_correction", mode="before")
    @classmethod
    def _correction_from_bool(cls, v):
        # the field was a bool before 'gradient' existed: stored scenarios keep loading
        return {True: "full", False: "off"}.get(v, v) if isinstance(v, bool) else v

    artificial_viscosity: float = Field(
        default=0.0, ge=0.0, le=1.0, description="Monaghan (1992) artificial viscosity alpha [-], [0, 1]; 0 switches it off."
    )
    density_diffusion: float = Field(
        default=0.0, ge=0.0, le=1.0, description="Molteni & Colagrossi (2009) delta-SPH density diffusion [-], [0, 1]; 0 switches it off.",
    )
    heat_solver: Literal["auto", "explicit", "implicit"] | None = Field(
        default="auto", description="Conduction step: explicit (thermal limit), implicit (backward Euler by CG), or auto (implicit with isph / implicit_wcsph where heat would set the step).",
    )
    thermal_dt_factor: float = Field(
        default=0.02, gt=0.0, le=0.25, description="Heat conduction limit factor [-], (0, 0.25]: dt <= factor h^2 rho0 c_p / k, at most the kernel's lattice bound.",
    )
    max_density_deviation: float = Field(
        default=0.3, gt=0.0, le=1.0, description="Stop the run when |rho/rho0 - 1| exceeds this [-], (0, 1]."
    )
    max_steps: int = Field(default=50_000_000, ge=1, le=10**10, description="Step budget [-], 1 to 1e10; the run fails clearly when exhausted.")
    threads: int | None = Field(
        default=None, ge=1, le=1024, description="Numba threads [-], 1 to 1024; default all cores, or 1 below 5,000 particles.",
    )

    @field_validator("kernel")
    @classmethod
    def _known_kernel(cls, v: str) -> str:
        if v not in KERNELS:
            raise ValueError(f"unknown kernel {v!r}; choose one of {', '.join(KERNELS)}")
        return v


# ---------------------------------------------------------------------------- scenario


class Scenario(BaseModel):
    """A complete simulation: geometry, material, numerics and output."""

    model_config = _STRICT

    @model_validator(mode="before")
    @classmethod
    def _plain_input(cls, data):
        return plain_python(data) if isinstance(data, dict) else data

    name: str = Field(default="custom", max_length=200, description="Label of the run [-].")
    dim: Literal[2, 3] = Field(default=2, description="Spatial dimension [-]: 2 or 3.")
    domain: Domain = Field(description="Simulation box [m] and periodic axes.")
    fluid: list[FluidBlock] = Field(min_length=1, max_length=1000, description="Fluid boxes [m] (at least one).")
    walls: list[WallBlock] = Field(default_factory=list, max_length=1000, description="Wall boxes [m] of boundary particles.")
    material: Material = Field(default_factory=Material, description="Density [kg/m3] and rheology.")
    heat: Heat | None = Field(
        default=None, description="Heat model (conduction, ambient exchange); default none: the run is isothermal."
    )
    gravity: Vector | None = Field(
        default=None,
        description="Body force per unit mass [m/s2] (gravity or a driving force), one number per dimension, "
        "each within +-1e6; default -9.81 along y in 2D, along z in 3D.",
    )
    dx: float = Field(gt=0.0, le=100.0, description="Particle spacing [m], (0, 100].")
    numerics: Numerics = Field(default_factory=Numerics, description="Kernel, sound speed, time-step factors.")
    t_end: float = Field(gt=0.0, le=1e6, description="Simulated end time [s], (0, 1e6].")
    output_interval: float | None = Field(
        default=None, gt=0.0, le=1e6, description="Simulated time between frames [s] (default t_end / 20)."
    )
    output_fields: list[str] = Field(
        default_factory=lambda: list(FIELDS),
        description="Per-frame fields to write besides positions: " + ", ".join(FIELDS) + ".",
    )
    output_precision: Literal["float64", "float32"] = Field(
        default="float64",
        description="Floating-point type of the per-frame fields on disk [-]: float64, or float32 (half the bytes, "
        "about 7 significant digits).",
    )
    output_compression: int = Field(
        default=0, ge=0, le=9,
        description="zlib level of the per-frame fields on disk [-], 0 (none) to 9, with the byte shuffle; "
        "one chunk per frame.",
    )
    stop_speed: float | None = Field(
        default=None, gt=0.0, le=1e4,
        description="End the run at the first frame where the largest fluid speed is below this [m/s], (0, 1e4], "
        "after an earlier frame was above it: the material has moved and stopped. Default: run to t_end.",
    )

    @field_validator("output_fields")
    @classmethod
    def _known_fields(cls, v: list[str]) -> list[str]:
        bad = [f for f in v if f not in FIELDS]
        if bad:
            raise ValueError(f"unknown output field(s) {bad}; choose from {', '.join(FIELDS)}")
        return list(dict.fromkeys(v))

    @model_validator(mode="after")
    def _consistent(self):
        d = self.dim
        if len(self.domain.lo) != d:
            raise SpecError(("domain", "lo"), f"domain.lo has {len(self.domain.lo)} components, dim is {d}")
        for name, blocks in (("fluid", self.fluid), ("walls", self.walls)):
            for k, b in enumerate(blocks):
                if len(b.lo) != d:
                    raise SpecError((name, k, "lo"), f"{name}[{k}].lo has {len(b.lo)} components, dim is {d}")
                if b.velocity is not None and len(b.velocity) != d:
                    raise SpecError((name, k, "velocity"), f"{name}[{k}].velocity has {len(b.velocity)} components, dim is {d}")
                if b.velocity is not None:
                    _finite(b.velocity, f"{name}[{k}].velocity", 1e4, (name, k, "velocity"))
                corners = b.corners(d)
                for a in range(d):
                    if corners[:, a].min() < self.domain.lo[a] - 1e-12 or corners[:, a].max() > self.domain.hi[a] + 1e-12:
                        raise SpecError((name, k), f"{name}[{k}] reaches outside the domain along axis {a}")
                if b.temperature is not None and self.heat is None:
                    raise SpecError((name, k, "temperature"), f"{name}[{k}].temperature is set but the scenario has no heat model ('heat')")
                if getattr(b, "shape", None) == "mesh" and d != 3:
                    raise SpecError((name, k, "shape"), f"{name}[{k}] has shape 'mesh': surface meshes fill 3D scenarios only")
        if self.material.thermal is not None and self.heat is None:
            raise SpecError(("material", "thermal"), "material.thermal makes the viscosity depend on temperature: it needs the heat model ('heat')")
        if self.gravity is not None:
            if len(self.gravity) != d:
                raise SpecError(("gravity",), f"gravity has {len(self.gravity)} components, dim is {d}")
            _finite(self.gravity, "gravity", loc=("gravity",))
        h = self.numerics.h_over_dx * self.dx
        for a, per in enumerate(self.periodic_axes()):
            length = self.domain.hi[a] - self.domain.lo[a]
            if per and length < 3.0 * h * (1.0 - 1e-9):
                raise SpecError(
                    ("domain", "periodic"), f"periodic axis {a} is {length:g} m long; it must be at least 3 kernel radii (3 h = {3 * h:g} m)"
                )
        num = self.numerics
        if num.viscosity_solver != "implicit":
            scheme = "morris" if num.viscous_scheme == "morris_full" and self.material.rheology.model == "newtonian" \
                else num.viscous_scheme
            bound = explicit_viscous_bound(num.kernel, d, num.h_over_dx, scheme)
            if num.viscous_dt_factor > bound:
                raise SpecError(
                    ("numerics", "viscous_dt_factor"), f"numerics.viscous_dt_factor = {num.viscous_dt_factor:g} is above the explicit viscous step's "
                    f"stability bound {bound:.4f} for the {num.kernel} kernel at h/dx = {num.h_over_dx:g} in {d}D "
                    f"({scheme} scheme; from the largest eigenvalue of the viscous operator on the lattice): the run "
                    "would end in noise. Lower it, or take viscosity_solver = 'implicit' (no viscous limit)"
                )
        if self.heat is not None and num.heat_solver != "implicit":
            # Brookshaw's conduction operator is the Morris viscous term's, with k / c_p for eta
            bound = explicit_viscous_bound(num.kernel, d, num.h_over_dx, "morris")
            if num.thermal_dt_factor > bound:
                raise SpecError(
                    ("numerics", "thermal_dt_factor"), f"numerics.thermal_dt_factor = {num.thermal_dt_factor:g} is above "
                    f"the explicit conduction step's stability bound {bound:.4f} for the {num.kernel} kernel at h/dx = "
                    f"{num.h_over_dx:g} in {d}D (from the largest eigenvalue of the conduction operator on the "
                    "lattice): the temperatures would oscillate. Lower it"
                )
        if num.viscosity_solver == "implicit" and num.viscosity_mean == "pair_shear_rate":
            raise SpecError(("numerics", "viscosity_mean"), "numerics.viscosity_mean = 'pair_shear_rate' depends on the "
                            "velocity differences; the implicit viscous step needs a linear operator: take "
                            "viscosity_solver = 'explicit' (or 'auto') or another mean")
        if num.kernel_correction == "quadratic" and d != 2:
            raise SpecError(("numerics", "kernel_correction"), "numerics.kernel_correction = 'quadratic' (the "
                            f"velocity gradient of a quadratic fit) is written for 2D scenes (got {d}D): take "
                            "'gradient' or 'full' there")
        if num.viscosity_solver == "implicit" and num.viscous_scheme == "stress_tensor":
            raise SpecError(("numerics", "viscosity_solver"), "numerics.viscosity_solver: the implicit viscous step takes the morris and morris_full "
                             "schemes, not stress_tensor")
        if num.pressure_solver == "implicit_wcsph":
            if num.viscosity_solver == "explicit":
                raise SpecError(("numerics", "viscosity_solver"), "numerics.pressure_solver = 'implicit_wcsph' solves "
                                "the pressure inside the implicit viscous step: it needs viscosity_solver = 'implicit' "
                                "or 'auto' (got 'explicit')")
            if num.viscous_scheme == "stress_tensor" or num.viscosity_mean == "pair_shear_rate":
                raise SpecError(("numerics", "pressure", "solver"), "numerics.pressure_solver = 'implicit_wcsph' needs the "
                                "implicit viscous step, which takes neither viscous_scheme = 'stress_tensor' nor "
                                "viscosity_mean = 'pair_shear_rate'")
            if num.implicit_time_scheme == "tr_bdf2":
                raise SpecError(("numerics", "implicit_time_scheme"), "numerics.implicit_time_scheme = 'tr_bdf2' does "
                                "not apply with pressure_solver = 'implicit_wcsph' (its acoustic term is backward Euler "
                                "over the whole step): take 'theta' or leave it unset")
        if self.output_interval is not None and self.output_interval > self.t_end * (1 + 1e-12):
            raise SpecError(("output_interval",), f"output_interval ({self.output_interval} s) exceeds t_end ({self.t_end} s)")
        return self

    # ------------------------------------------------------------------ derived views

    def periodic_axes(self) -> list[bool]:
        return list(self.domain.periodic) if self.domain.periodic is not None else [False] * self.dim

    def body_force(self) -> np.ndarray:
        """The body force per unit mass as a 3-vector (z = 0 in 2D)."""
        g = np.zeros(3)
        if self.gravity is None:
            g[self.dim - 1] = -9.81
        else:
            g[: self.dim] = self.gravity
        return g

    def frame_interval(self) -> float:
        return self.output_interval if self.output_interval is not None else self.t_end / 20.0
