"""The numerics a run uses: every default and automatic choice, made in one place.

:func:`resolve` turns a scenario's numerics into concrete values (no ``"auto"``; ``None`` only
for a setting the chosen method does not use). The runner steps the resolved scenario and
writes its numerics into the trajectory (the ``numerics`` attribute, beside the ``scenario``
as given), so what a run did can be read from its file, and running the scenario with the
recorded numerics reproduces it bit for bit.

The automatic rule (the table that justifies it: ``docs/numerics.md``):

* pressure: ``implicit_wcsph`` for a 2D free-surface flow of constant viscosity without heat from
  :data:`IMPLICIT_WCSPH_FROM` particles (the dam breaks: far fewer steps at the front and column of WCSPH
  or nearer Martin & Moyce, no energy gained, the tank at rest; below that size a first run's extra
  compile outweighs the steps saved); ``wcsph`` otherwise. ISPH is faster still
  on the dam break but its 20 x 20 tank does not stay at rest (docs/stability.md); in confined flows
  the incompressible solvers save no step, and a yield-stress deposit moves with their long steps.
* viscous step: ``implicit`` for a shear- or temperature-dependent law whose explicit viscous
  limit would be at least :data:`IMPLICIT_CROSSOVER` times shorter than every other limit of
  the run (its largest viscosity over its temperatures, at rest and at the flow's shear rate:
  the plug's regularised plateau, stiffness the flow does not need resolved in time), where the
  scheme allows it (not ``stress_tensor`` nor ``pair_shear_rate``); ``explicit`` otherwise. A
  constant viscosity stays explicit: its viscous limit is the flow's own diffusion time (the
  Couette start-up was 16x less accurate with the implicit step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sphflow.derived import Derived, derive
from sphflow.engine.rheology import thermal_parameters, viscosity_at
from sphflow.spec import PRESSURE_METHODS, Scenario

#: the explicit viscous limit must be this many times shorter than the run's other limits before the
#: implicit step is taken: the J = 1e4 slump (110) 22x faster, its deposit 0.6 % apart; below 20 every
#: validated slump and spread keeps its explicit figures (Pashias at H/dx 20: 16, spread: 2-9; docs/numerics.md)
IMPLICIT_CROSSOVER = 20.0
#: below this many particles one thread is faster than two: waking the pool costs more than the work it
#: shares (2-core kind, 2026-12-24, two-thread over one-thread rate, two runs: 2D 1,941 0.51-0.77, 3,960
#: 0.78-0.82, 5,886 1.10-1.51; 3D 2,868 0.93, 6,152 1.06-1.49; docs/benchmarks/scaling.md)
SERIAL_BELOW = 5000
#: the implicit theta step's time-error tolerance: every channel start-up within 2 % of the explicit run at
#: every frame (J = 1e2 / 1e3: 1.4 / 1.6 %); off (1) under ISPH, whose viscoplastic result moves away from
#: WCSPH's at shorter steps (docs/numerics.md)
TIME_TOLERANCE = 1e-5
#: implicit WCSPH's for a shear- or temperature-dependent law, whose estimate holds the acoustic term
#: too: the J = 1e3 slump's deposit within 0.5 % of WCSPH's (1 % off). Off for a constant viscosity:
#: the dam_break scene's front and column as near Martin & Moyce without it in 6x fewer steps (docs/numerics.md)
ACOUSTIC_TIME_TOLERANCE = 1e-4
#: a fluid filling less than this share of the domain less its walls has a free surface
FILLED = 0.95
#: the automatic choice takes implicit WCSPH from this many particles: below, a first run's extra cold
#: compile (about 18 s) outweighs the steps it saves (warm, implicit WCSPH is faster there too: docs/numerics.md)
IMPLICIT_WCSPH_FROM = 5000


@dataclass(frozen=True)
class Choice:
    """What :func:`resolve` chose for the two methods, and why (one line each)."""

    viscosity_solver: str
    viscosity_reason: str
    pressure_solver: str
    pressure_reason: str

    def line(self) -> str:
        return (f"viscosity_solver = {self.viscosity_solver} ({self.viscosity_reason}); "
                f"pressure_solver = {self.pressure_solver} ({self.pressure_reason})")


def scene_temperatures(s: Scenario) -> list[float]:
    """The temperatures a run starts from or is held at [K]: the initial one, the blocks' and walls', the
    ambient where it exchanges heat; empty without the heat model."""
    if s.heat is None:
        return []
    temps = [s.heat.initial_temperature] + [b.temperature for b in [*s.fluid, *s.walls] if b.temperature is not None]
    if s.heat.ambient_temperature is not None and s.heat.ambient_exchange > 0.0:
        temps.append(s.heat.ambient_temperature)
    return temps


def largest_viscosity(s: Scenario, d: Derived) -> float:
    """The law's largest viscosity over the run's temperatures, at rest and at the flow's shear rate [Pa s]."""
    thermal = thermal_parameters(s.material)
    temps = scene_temperatures(s) or [0.0]
    params = np.array(d.law_parameters, dtype=np.float64)
    rates = (0.0, d.reference_speed / d.reference_length)
    return max(float(viscosity_at(d.law_id, params, thermal, float(t), g)) for t in temps for g in rates)


def _flow_limits(s: Scenario, d: Derived, pressure_solver: str) -> list[float]:
    """The steps the flow allows at the reference speed [s]: WCSPH's sound limit or the incompressible
    solvers' Courant limit (the given one, or the solver's default), and the force limit on the body force."""
    num = s.numerics
    speed = d.reference_speed
    if pressure_solver == "wcsph":
        limits = [num.cfl * d.h / (d.sound_speed + speed)]
    else:
        method = num.pressure if num.pressure.solver == pressure_solver else PRESSURE_METHODS[pressure_solver]()
        limits = [method.courant * d.h / speed]
    g = float(np.linalg.norm(s.body_force()))
    if g > 0.0:
        limits.append(num.force_dt_factor * math.sqrt(d.h / g))
    return limits


def explicit_viscous_limit(s: Scenario, d: Derived) -> float:
    """The explicit viscous limit ``viscous_dt_factor h^2 rho0 / eta_max`` at the law's largest
    viscosity (:func:`largest_viscosity`) [s]; inf for an inviscid law."""
    eta = largest_viscosity(s, d)
    return s.numerics.viscous_dt_factor * d.h**2 * s.material.rho0 / eta if eta > 0.0 else math.inf


def stiffness(s: Scenario, d: Derived, pressure_solver: str) -> float:
    """The run's other limits over its explicit viscous limit (how many explicit viscous steps one
    step of the other limits would take; the rule's measure)."""
    others = _flow_limits(s, d, pressure_solver)
    if _heat_solver(s, d, pressure_solver) == "explicit":
        others.append(thermal_limit(s, d))
    return min(others) / explicit_viscous_limit(s, d)


def thermal_limit(s: Scenario, d: Derived) -> float:
    """The explicit conduction limit [s]: ``thermal_dt_factor h^2 / kappa``, and with the ambient exchange
    a quarter of its relaxation time at the surface (inf without heat)."""
    hm = s.heat
    if hm is None:
        return math.inf
    dt = s.numerics.thermal_dt_factor * d.h**2 / hm.diffusivity(s.material.rho0)
    if hm.ambient_exchange > 0.0:
        # the exchange relaxes a surface particle at 2 h_a |grad c| / (rho c_p), with |grad c| below
        # 2 / h: forward Euler is stable (and smooth) below a quarter of that
        dt = min(dt, 0.25 * s.material.rho0 * hm.heat_capacity * d.h / (4.0 * hm.ambient_exchange))
    return dt


def _heat_solver(s: Scenario, d: Derived, pressure_solver: str) -> str | None:
    """The conduction step: the one named, else implicit with an incompressible pressure solver where
    the explicit thermal limit is shorter than the flow's limits (heat would set the step), else
    explicit (WCSPH: its sound step is short; docs/numerics.md); None without heat."""
    if s.heat is None:
        return None
    num = s.numerics
    if num.heat_solver in ("explicit", "implicit"):
        return num.heat_solver
    if pressure_solver == "wcsph":
        return "explicit"
    return "implicit" if thermal_limit(s, d) < min(_flow_limits(s, d, pressure_solver)) else "explicit"


def _box_volume(block, dim: int) -> float:
    return float(np.prod([hi - lo for lo, hi in zip(block.lo[:dim], block.hi[:dim])]))


def has_free_surface(s: Scenario) -> bool:
    """Whether the fluid leaves part of the domain empty (a channel between walls fills it)."""
    room = _box_volume(s.domain, s.dim) - sum(_box_volume(w, s.dim) for w in s.walls)
    return sum(_box_volume(b, s.dim) for b in s.fluid) < FILLED * room


def constant_viscosity(s: Scenario) -> bool:
    """Whether the material's viscosity depends on neither the shear rate nor the temperature."""
    return s.material.rheology.model == "newtonian" and s.material.thermal is None


def _explicit_scheme(num) -> bool:
    """Whether the viscous scheme needs the explicit viscous step (the implicit one takes morris / morris_full)."""
    return num.viscous_scheme == "stress_tensor" or num.viscosity_mean == "pair_shear_rate"


def _automatic_pressure(s: Scenario, particles: int) -> tuple[str, str]:
    """Implicit WCSPH for a 2D free-surface flow of constant viscosity without heat from
    :data:`IMPLICIT_WCSPH_FROM` particles (the dam breaks of docs/numerics.md); WCSPH otherwise."""
    num = s.numerics
    if not constant_viscosity(s) or s.heat is not None:
        return "wcsph", "auto: WCSPH (a shear- or temperature-dependent law, or heat)"
    if s.dim != 2:
        return "wcsph", "auto: WCSPH (3D)"
    if not has_free_surface(s):
        return "wcsph", "auto: WCSPH (no free surface)"
    if num.viscosity_solver == "explicit" or _explicit_scheme(num):
        return "wcsph", "auto: WCSPH (the explicit viscous step asked for)"
    if particles < IMPLICIT_WCSPH_FROM:
        return "wcsph", f"auto: WCSPH ({particles:,} particles, below {IMPLICIT_WCSPH_FROM:,}: a short run)"
    return "implicit_wcsph", f"auto: implicit WCSPH (2D free surface, constant viscosity, {particles:,} particles)"


def choose(s: Scenario, d: Derived, particles: int) -> Choice:
    """The two methods for ``s`` of ``particles`` particles: the user's where named, else the automatic rule."""
    num = s.numerics
    pressure, why_p = num.pressure_solver, "set"
    if pressure == "auto":
        pressure, why_p = _automatic_pressure(s, particles)
    viscous, why_v = num.viscosity_solver, "set"
    if pressure == "implicit_wcsph" and viscous == "auto":
        viscous, why_v = "implicit", "auto: implicit_wcsph solves inside the implicit viscous step"
    elif viscous == "auto":
        ratio = stiffness(s, d, pressure)
        if _explicit_scheme(num):
            viscous, why_v = "explicit", f"auto: {num.viscous_scheme} / {num.viscosity_mean} need the explicit step"
        elif constant_viscosity(s):
            viscous, why_v = "explicit", "auto: constant viscosity, whose limit is the flow's own diffusion time"
        elif ratio >= IMPLICIT_CROSSOVER:
            viscous, why_v = "implicit", f"auto: the explicit viscous limit {ratio:.3g}x shorter than the others"
        else:
            viscous, why_v = "explicit", f"auto: the explicit viscous limit {ratio:.3g}x shorter than the others"
    return Choice(viscous, why_v, pressure, why_p)


def _threads(s: Scenario, particles: int) -> int:
    import numba

    if s.numerics.threads is not None:
        return min(s.numerics.threads, numba.config.NUMBA_NUM_THREADS)
    return 1 if particles < SERIAL_BELOW else numba.config.NUMBA_NUM_THREADS


def resolve(s: Scenario, particles: int | None = None) -> tuple[Scenario, Choice]:
    """``s`` with every numerics value concrete, and the method choice; ``particles`` (the run's
    count) sets the default thread count (counted from the blocks when not given)."""
    d = derive(s)
    num = s.numerics
    if particles is None:
        from sphflow.particles import build_particles

        particles = build_particles(s, d).n
    choice = choose(s, d, particles)
    constant = s.material.rheology.model == "newtonian"
    # with a constant viscosity div(eta (grad v)^T) = eta grad(div v): zero for the incompressible flow
    # weak compressibility stands for, so morris_full is the Morris term alone
    scheme = "morris" if num.viscous_scheme == "morris_full" and constant else num.viscous_scheme
    morris = scheme == "morris"
    values = {
        "sound_speed": d.sound_speed, "reference_speed": d.reference_speed, "reference_length": d.reference_length,
        "viscous_scheme": scheme, "viscosity_solver": choice.viscosity_solver,
        "pressure": num.pressure if num.pressure.solver == choice.pressure_solver
        else PRESSURE_METHODS[choice.pressure_solver](),
    }
    if choice.viscosity_solver == "implicit":
        acoustic = choice.pressure_solver == "implicit_wcsph"
        time_scheme = num.implicit_time_scheme or ("tr_bdf2" if morris and not acoustic else "theta")
        values.update(
            implicit_time_scheme=time_scheme,
            implicit_theta=num.implicit_theta if num.implicit_theta is not None else (0.5 if morris else 1.0),
            # implicit WCSPH iterates a shear-dependent law once more (its long steps make the lag the
            # largest error); a constant viscosity does not depend on the velocity
            picard_iterations=num.picard_iterations or (2 if acoustic and not constant else 1),
            implicit_wall_passes=num.implicit_wall_passes or (2 if time_scheme == "tr_bdf2" else 1),
            implicit_time_tolerance=num.implicit_time_tolerance or (
                1.0 if choice.pressure_solver == "isph" or time_scheme == "tr_bdf2"
                or (acoustic and constant_viscosity(s))
                else ACOUSTIC_TIME_TOLERANCE if acoustic else TIME_TOLERANCE),
        )
    else:
        values.update(implicit_time_scheme=None, implicit_theta=None, picard_iterations=None,
                      implicit_wall_passes=None, implicit_time_tolerance=None)
    values["heat_solver"] = _heat_solver(s, d, choice.pressure_solver)
    values["threads"] = _threads(s, particles)
    return s.model_copy(update={"numerics": num.model_copy(update=values)}), choice
