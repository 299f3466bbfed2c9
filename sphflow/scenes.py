"""Built-in scenes: functions returning a :class:`~sphflow.spec.Scenario`.

All lengths are in metres, ``dx`` is the particle spacing, gravity points along -y in
2D and -z in 3D. Every scene also takes ``t_end``, ``output_interval``, ``dim``,
``output_fields`` and every :class:`~sphflow.spec.Numerics` field (``kernel``,
``h_over_dx``, ``sound_speed``, ``mach``, ``cfl``, ...) as keywords.

Walls are ``ceil(h/dx)`` particle layers thick, so every fluid particle near a wall
has a full kernel support.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, Literal

from pydantic import ConfigDict, NonNegativeFloat, PositiveFloat, PositiveInt, validate_call

from sphflow.analytic import channel_profile
from sphflow.spec import FLAT_PRESSURE_KEYS, FluidBlock, Newtonian, Numerics, Rheology, Scenario, WallBlock, plain_python

_NUMERICS_FIELDS = set(Numerics.model_fields) | set(FLAT_PRESSURE_KEYS)  # the flat pressure keys: a shorthand
_COMMON = {"t_end", "output_interval", "output_fields", "output_precision", "output_compression", "name"}

SCENES: dict[str, Callable[..., Scenario]] = {}


def _register(fn):
    """Register a scene; its arguments are validated (bad input names the parameter)."""
    # strict: a string is no number ("1e-4" for dx is refused, naming dx); NaN and inf are no numbers either
    checked = validate_call(fn, config=ConfigDict(strict=True, allow_inf_nan=False))

    @functools.wraps(fn)
    def scene(*args, **kwargs):
        # tuples and NumPy numbers are fine from Python callers (strings are still refused)
        return checked(*plain_python(list(args)), **plain_python(kwargs))

    SCENES[fn.__name__] = scene
    return scene


def _split(kwargs: dict[str, Any], scene: str) -> tuple[dict, dict]:
    """Numerics keywords and the common ones; anything else is an error naming the key."""
    numerics, common = {}, {}
    for k, v in kwargs.items():
        if k in _NUMERICS_FIELDS:
            numerics[k] = v
        elif k in _COMMON:
            common[k] = v
        else:
            raise TypeError(f"{scene}() got an unexpected keyword argument {k!r}")
    return numerics, common


def _rheology(rheology):
    return Newtonian(viscosity=1e-3) if rheology is None else rheology


def _layers(numerics: dict, dx: float) -> float:
    """Wall thickness: whole particle layers covering the kernel radius."""
    h_over_dx = numerics.get("h_over_dx", Numerics.model_fields["h_over_dx"].default)
    return math.ceil(h_over_dx - 1e-9) * dx


def _vec(dim: int, **axes: float) -> list[float]:
    out = [0.0] * dim
    for name, value in axes.items():
        out["xyz".index(name)] = value
    return out


def _scenario(name: str, dim: int, common: dict, numerics: dict, **fields) -> Scenario:
    out = dict(name=common.get("name", name), dim=dim, numerics=Numerics(**numerics), **fields)
    for k in ("t_end", "output_interval", "output_fields", "output_precision", "output_compression", "stop_speed"):
        if k in common:
            out[k] = common[k]
    return Scenario(**out)


def _whole(length: float, dx: float) -> float:
    """``length`` rounded to a whole number (at least one) of spacings, so blocks share a lattice."""
    return max(1, round(length / dx)) * dx


def _periodic_length(dx: float, numerics: dict, columns: int | None) -> float:
    """Length of a periodic strip: at least 3 kernel radii, a whole number of columns."""
    h_over_dx = numerics.get("h_over_dx", Numerics.model_fields["h_over_dx"].default)
    n = columns if columns is not None else int(math.ceil(3 * h_over_dx + 1))
    return n * dx


@_register
def hydrostatic(depth: PositiveFloat = 0.1, width: PositiveFloat = 0.1, dx: PositiveFloat = 0.005, *,
                rho0: PositiveFloat = 1000.0, rheology: Rheology | None = None, gravity: NonNegativeFloat = 9.81,
                dim: Literal[2, 3] = 2, t_end: PositiveFloat = 0.5, **kw) -> Scenario:
    """Water at rest in a tank (floor and side walls); pressure should be ``rho0 g (H - y)``.

    In 3D the tank is ``width x width`` in plan and the depth is along z.
    """
    numerics, common = _split(kw, "hydrostatic")
    numerics.setdefault("reference_speed", math.sqrt(2 * gravity * depth))
    t = _layers(numerics, dx)
    up = dim - 1
    top = depth + 4 * dx
    plan = [width] * (dim - 1)
    fluid_hi = plan + [depth]
    return _scenario(
        "hydrostatic", dim, common, numerics,
        domain={"lo": [-t] * dim, "hi": [e + t for e in plan] + [top + t]},
        fluid=[FluidBlock(lo=[0.0] * dim, hi=fluid_hi)],
        walls=_tank_walls(plan, top, t),
        material={"rho0": rho0, "rheology": _rheology(rheology)},
        gravity=_vec(dim, **{"xyz"[up]: -gravity}),
        dx=dx, t_end=t_end,
    )


def _tank_walls(plan: list[float], wall_top: float, t: float) -> list[WallBlock]:
    """A floor under ``[0, plan]`` and side walls up to ``wall_top`` on every horizontal axis,
    all ``t`` thick (the last axis is vertical); corners overlap and are deduplicated."""
    dim = len(plan) + 1
    outer = [e + t for e in plan]
    walls = [WallBlock(lo=[-t] * dim, hi=outer + [0.0])]
    for a in range(dim - 1):
        lo, hi = [-t] * (dim - 1) + [0.0], outer + [wall_top]
        left_hi, right_lo = list(hi), list(lo)
        left_hi[a] = 0.0
        right_lo[a] = plan[a]
        walls += [WallBlock(lo=lo, hi=left_hi), WallBlock(lo=right_lo, hi=hi)]
    return walls


def _channel_correction(numerics: dict, rheology) -> None:
    """Poiseuille takes the kernel correction by default: for a Newtonian fluid it removes
    the lattice moment's 0.26 % (2e-6 left at 20 and 40 across). Not Couette, whose error
    is 1e-7 either way and whose start-up error it raises (0.17 % against under 0.1 % at
    t = 0.1 s, 20 across); not the slumps, where it costs accuracy (docs/benchmarks.md,
    issue 13).

    A shear-dependent law (the yield-stress channels) takes, with the explicit viscous
    step, the correction with the pair viscosity at the pair's shear rate (the correction
    alone, or with the implicit step, cost accuracy there). Measured at 10 / 20 / 40
    across, wall stress 2.5 tau0 (docs/benchmarks.md): Mendes-Dutra J = 10 10.3 / 2.26 /
    0.58 % -> 2.80 / 0.55 / 0.20 %, J = 1 1.27 / 0.43 / 0.31 % -> 2.11 / 0.22 / 0.077 %,
    Bingham 2.35 / 0.53 / 0.081 % -> 0.70 / 0.23 / 0.060 %. (The walls' fitted gradient,
    ``wall_gradient = fit``, changes nothing here: in a channel the pair rate is the
    secant rate whatever the walls' gradient.)
    """
    if rheology.model == "newtonian":
        numerics.setdefault("kernel_correction", "full")
    elif numerics.get("viscosity_solver", "auto") in ("auto", "explicit"):
        numerics.setdefault("kernel_correction", "full")
        numerics.setdefault("viscosity_mean", "pair_shear_rate")


def _channel(width: float, dx: float, dim: int, columns: int | None, numerics: dict,
             top_velocity: list[float] | None) -> dict:
    """Fluid between walls at y = 0 and y = width, periodic along x (and z in 3D)."""
    t = _layers(numerics, dx)
    length = _periodic_length(dx, numerics, columns)
    lo, hi = [0.0] * dim, [length] * dim
    lo[1], hi[1] = -t, width + t
    fluid_hi = [length] * dim
    fluid_hi[1] = width
    floor_lo, floor_hi = [0.0] * dim, [length] * dim
    floor_lo[1], floor_hi[1] = -t, 0.0
    roof_lo, roof_hi = [0.0] * dim, [length] * dim
    roof_lo[1], roof_hi[1] = width, width + t
    periodic = [True] * dim
    periodic[1] = False
    return dict(
        domain={"lo": lo, "hi": hi, "periodic": periodic},
        fluid=[FluidBlock(lo=[0.0] * dim, hi=fluid_hi, hydrostatic=False)],
        walls=[WallBlock(lo=floor_lo, hi=floor_hi), WallBlock(lo=roof_lo, hi=roof_hi, velocity=top_velocity)],
    )


@_register
def poiseuille(width: PositiveFloat = 1e-3, dx: PositiveFloat | None = None, body_force: float = 1e-4,
               rheology: Rheology | None = None, rho0: PositiveFloat = 1000.0, t_end: PositiveFloat = 1.0, *,
               dim: Literal[2, 3] = 2, columns: PositiveInt | None = None, **kw) -> Scenario:
    """Start-up of plane Poiseuille flow: walls at y = 0 and y = width, periodic in x.

    Driven by ``body_force`` [m/s2] along x from rest. Default rheology: Newtonian with
    kinematic viscosity 1e-6 m2/s; default ``dx = width / 40``. ``columns``: particles
    along the periodic length (default enough for 3 kernel radii). A Newtonian fluid
    takes the kernel correction unless ``kernel_correction`` says otherwise.
    """
    dx = width / 40 if dx is None else dx
    numerics, common = _split(kw, "poiseuille")
    rheo = _rheology(rheology)
    if "reference_speed" not in numerics and body_force != 0:
        # the steady centreline speed of this law, from its flow curve
        u_max = channel_profile([0.5 * width], width, abs(body_force), rho0, rheo.model,
                                rheo.law_parameters(), samples=401)[0]
        if math.isfinite(u_max) and u_max > 0:
            numerics["reference_speed"] = float(u_max)
    numerics.setdefault("reference_length", width)
    _channel_correction(numerics, rheo)
    return _scenario(
        "poiseuille", dim, common, numerics,
        **_channel(width, dx, dim, columns, numerics, None),
        material={"rho0": rho0, "rheology": rheo},
        gravity=_vec(dim, x=body_force),
        dx=dx, t_end=t_end,
    )


@_register
def couette(width: PositiveFloat = 1e-3, dx: PositiveFloat | None = None, wall_velocity: float = 1.25e-5,
            rheology: Rheology | None = None, rho0: PositiveFloat = 1000.0, t_end: PositiveFloat = 1.0, *,
            dim: Literal[2, 3] = 2, columns: PositiveInt | None = None, **kw) -> Scenario:
    """Start-up of plane Couette flow: the wall at y = width moves at ``wall_velocity`` along x from t = 0.

    The wall at y = 0 is fixed; periodic in x (and z in 3D); no body force.
    """
    dx = width / 40 if dx is None else dx
    numerics, common = _split(kw, "couette")
    numerics.setdefault("reference_speed", abs(wall_velocity))
    numerics.setdefault("reference_length", width)
    rheo = _rheology(rheology)
    return _scenario(
        "couette", dim, common, numerics,
        **_channel(width, dx, dim, columns, numerics, _vec(dim, x=wall_velocity)),
        material={"rho0": rho0, "rheology": rheo},
        gravity=[0.0] * dim,
        dx=dx, t_end=t_end,
    )


@_register
def dam_break(column_width: PositiveFloat = 0.05715, column_height: PositiveFloat | None = None,
              tank_length: PositiveFloat | None = None, dx: PositiveFloat | None = None,
              rheology: Rheology | None = None, t_end: PositiveFloat | None = None, *,
              rho0: PositiveFloat = 1000.0, gravity: NonNegativeFloat = 9.81, depth: PositiveFloat | None = None,
              dim: Literal[2, 3] = 2, **kw) -> Scenario:
    """Collapse of a fluid column against the left wall of a tank (Martin & Moyce 1952).

    Defaults follow Martin & Moyce: ``column_width = a = 2.25 in``, ``column_height = 2 a``,
    ``tank_length = 5 a`` (the surge front reaches ``4.1 a`` in their table), water, and
    ``dx = a / 20``. The tank walls rise to twice the column height and the top is open
    (the domain extends to three column heights). In 3D the tank is ``depth`` deep along
    y (default the column width) and gravity is along -z.
    ``t_end`` defaults to the front reaching the far wall in shallow-water theory,
    ``tank_length / (2 sqrt(g H))`` plus the release. Numerics default to Monaghan
    artificial viscosity ``alpha = 0.02`` and delta-SPH ``density_diffusion = 0.1``.
    """
    a = column_width
    hgt = 2 * a if column_height is None else column_height
    length = 5 * a if tank_length is None else tank_length
    dx = a / 20 if dx is None else dx
    numerics, common = _split(kw, "dam_break")
    # The surge is nearly inviscid: Monaghan's alpha = 0.02 and delta-SPH 0.1 (the usual
    # WCSPH choice) keep the impact on the far wall and the splash stable.
    numerics.setdefault("artificial_viscosity", 0.02)
    numerics.setdefault("density_diffusion", 0.1)
    numerics.setdefault("reference_speed", math.sqrt(2 * gravity * hgt))
    numerics.setdefault("reference_length", hgt)
    if t_end is None:
        t_end = round(length / (2 * math.sqrt(gravity * hgt)) + math.sqrt(hgt / gravity), 3)
    t = _layers(numerics, dx)
    up = dim - 1
    wall_top = 2 * hgt
    if dim == 2:
        extent = [length]
    else:
        extent = [length, a if depth is None else depth]
    fluid_hi = [a] + extent[1:] + [hgt]
    return _scenario(
        "dam_break", dim, common, numerics,
        domain={"lo": [-t] * dim, "hi": [e + t for e in extent] + [3 * hgt]},
        fluid=[FluidBlock(lo=[0.0] * dim, hi=fluid_hi)],
        walls=_tank_walls(extent, wall_top, t),
        material={"rho0": rho0, "rheology": _rheology(rheology)},
        gravity=_vec(dim, **{"xyz"[up]: -gravity}),
        dx=dx, t_end=t_end,
    )


@_register
def slump(column_width: PositiveFloat = 0.1, column_height: PositiveFloat = 0.1, dx: PositiveFloat | None = None,
          rheology: Rheology | None = None, t_end: PositiveFloat | None = None, *, rho0: PositiveFloat = 1000.0,
          gravity: PositiveFloat = 9.81, floor_length: PositiveFloat | None = None, dim: Literal[2, 3] = 2,
          stop_speed: PositiveFloat | None = None, **kw) -> Scenario:
    """A yield-stress column released on a floor, run until it stops (slump test).

    2D: a plane-strain column ``column_width`` wide; 3D: a cylinder of diameter
    ``column_width``. The column stands at the centre of a floor ``floor_length`` long
    (default 6 column widths, or wider for a tall column) with no side walls; gravity
    along -y (2D) or -z (3D). Default rheology: Bingham with ``tau0 = 0.1 rho0 g H``
    (dimensionless yield stress 0.1), plastic viscosity ``0.01 rho0 sqrt(g H) H`` and
    Papanastasiou time ``100 sqrt(H / g)``, so a stopped column creeps at about
    ``H / m``, a hundredth of the slump speed. Default ``dx = H / 20``; ``t_end``
    defaults to ``40 sqrt(H / g)``; the run ends when the largest speed falls below
    ``stop_speed`` (default ``0.02 sqrt(g H)``, checked at every frame).
    """
    hgt = column_height
    dx = hgt / 20 if dx is None else dx
    numerics, common = _split(kw, "slump")
    t_scale = math.sqrt(hgt / gravity)
    if rheology is None:
        rheology = {"model": "bingham", "tau0": 0.1 * rho0 * gravity * hgt,
                    "plastic_viscosity": 0.01 * rho0 * math.sqrt(gravity * hgt) * hgt, "m": 100 * t_scale}
    numerics.setdefault("reference_speed", math.sqrt(2 * gravity * hgt))
    numerics.setdefault("reference_length", hgt)
    t_end = 40 * t_scale if t_end is None else t_end
    common.setdefault("output_interval", min(t_scale / 2, t_end))
    length = max(6 * column_width, 6 * hgt) if floor_length is None else floor_length
    t = _layers(numerics, dx)
    up = dim - 1
    # the column's lattice is aligned with the floor's: both are whole spacings from x = 0
    half = _whole(0.5 * length, dx)
    w = 2 * _whole(0.5 * column_width, dx)
    lo_col = [-0.5 * w] * (dim - 1) + [0.0]
    hi_col = [0.5 * w] * (dim - 1) + [hgt]
    return _scenario(
        "slump", dim, {**common, "stop_speed": stop_speed or 0.02 * math.sqrt(gravity * hgt)}, numerics,
        domain={"lo": [-half] * (dim - 1) + [-t], "hi": [half] * (dim - 1) + [2 * hgt]},
        fluid=[FluidBlock(lo=lo_col, hi=hi_col, shape="cylinder")],
        walls=[WallBlock(lo=[-half] * (dim - 1) + [-t], hi=[half] * (dim - 1) + [0.0])],
        material={"rho0": rho0, "rheology": rheology},
        gravity=_vec(dim, **{"xyz"[up]: -gravity}),
        dx=dx, t_end=t_end,
    )


def build(scene: str, /, **overrides) -> Scenario:
    """A built-in scene by name, with keyword overrides (``name`` among them labels the run)."""
    if scene not in SCENES:
        raise KeyError(f"unknown scene {scene!r}; built-in scenes: {', '.join(SCENES)}")
    return SCENES[scene](**overrides)


# ---------------------------------------------------------------------------- applications


def _mendes_dutra_law(tau0: float, viscosity_scale: float, J: float, n: float = 0.5) -> dict:
    """A Mendes-Dutra law in J form from its yield stress and viscosity scale."""
    return {"model": "mendes_dutra", "n": n, "J": J, "shear_rate_scale": tau0 / viscosity_scale,
            "viscosity_scale": viscosity_scale}


_SHAPES = {"box": "box", "cylinder": "cylinder", "sphere": "ellipsoid", "mesh": "mesh"}


@_register
def melting(shape: Literal["box", "cylinder", "sphere", "mesh"] = "box", size: PositiveFloat = 0.1,
            height: PositiveFloat | None = None, dx: PositiveFloat | None = None, *, mesh: str | None = None,
            heat: bool = True, object_temperature: PositiveFloat = 300.0, plate_temperature: PositiveFloat = 400.0,
            T_solid: PositiveFloat = 310.0, T_liquid: PositiveFloat = 340.0,
            J_solid: NonNegativeFloat = 300.0, J_liquid: NonNegativeFloat = 1.0,
            yield_stress: PositiveFloat | None = None, viscosity_scale: PositiveFloat = 1.0,
            diffusivity: PositiveFloat | None = None, heat_capacity: PositiveFloat = 1000.0,
            ambient_temperature: PositiveFloat | None = None, ambient_exchange: NonNegativeFloat = 0.0,
            plate_length: PositiveFloat | None = None, rho0: PositiveFloat = 1000.0, gravity: PositiveFloat = 9.81,
            dim: Literal[2, 3] = 2, t_end: PositiveFloat | None = None, **kw) -> Scenario:
    """A solid object resting on a hot plate melts from below and spreads (the seed's application).

    The object, ``size`` wide (and ``height`` tall, default ``size``), is a box, a vertical
    cylinder, a sphere (in 2D: a rectangle, the rectangle, a disc) or, in 3D, a user's
    closed surface mesh (``mesh``: an STL or OBJ path, scaled to fit the ``size x size x
    height`` box and resting on the plate). It stands on a plate ``plate_length`` long
    (default 3 sizes) held at ``plate_temperature``, with rims half the object's height at
    its ends (adiabatic); the rest
    of its surface exchanges heat with the ambient when ``ambient_exchange > 0``.

    The material is the seed's Mendes-Dutra law (n = 0.5) whose jump number falls from
    ``J_solid`` at ``T_solid`` to ``J_liquid`` at ``T_liquid`` (:class:`~sphflow.spec.JumpRamp`),
    with yield stress ``yield_stress`` (default ``0.5 rho0 g height``: below it the cold
    object only creeps, at its plateau viscosity ``(J_solid + 1) viscosity_scale``) and
    viscosity scale ``viscosity_scale`` [Pa s]. The thermal diffusivity (default
    ``height^2 / (10 sqrt(height / g))``) is chosen so the melt front crosses the object in a
    few gravitational times: an explicit solver's step is set by the cold object's
    viscosity, so a physically slow melt would cost millions of steps (the numbers are
    scaled, as in the seed's demonstrations). ``heat = False`` drops the heat model (the
    object stays at ``J_solid``; the engine then does no heat work at all).
    ``t_end`` defaults to ``8 sqrt(height / g)``.
    """
    hgt = size if height is None else height
    dx = min(size, hgt) / 20 if dx is None else dx
    numerics, common = _split(kw, "melting")
    if shape == "mesh":
        if mesh is None:
            raise ValueError("shape 'mesh' needs mesh= the path of a closed STL or OBJ surface")
        if dim != 3:
            raise ValueError("shape 'mesh' is 3D: pass dim=3")
    elif mesh is not None:
        raise ValueError(f"mesh= is given but shape is {shape!r}; pass shape='mesh'")
    t_scale = math.sqrt(hgt / gravity)
    t_end = 8 * t_scale if t_end is None else t_end
    common.setdefault("output_interval", t_end / 40)
    tau0 = 0.5 * rho0 * gravity * hgt if yield_stress is None else yield_stress
    alpha = hgt * hgt / (10 * t_scale) if diffusivity is None else diffusivity
    numerics.setdefault("reference_speed", math.sqrt(2 * gravity * hgt))
    numerics.setdefault("reference_length", hgt)
    t = _layers(numerics, dx)
    up = dim - 1
    length = 3 * size if plate_length is None else plate_length
    half = _whole(0.5 * length, dx)
    w = 2 * _whole(0.5 * size, dx)
    h_obj = _whole(hgt, dx)
    rim = max(2 * t, _whole(0.5 * h_obj, dx))
    plan_lo, plan_hi = [-half - t] * (dim - 1), [half + t] * (dim - 1)
    walls = [WallBlock(lo=plan_lo + [-t], hi=plan_hi + [0.0], temperature=plate_temperature if heat else None)]
    for a in range(dim - 1):
        lo_r, hi_r = list(plan_lo) + [0.0], list(plan_hi) + [rim]
        left, right = list(hi_r), list(lo_r)
        left[a], right[a] = -half, half
        walls += [WallBlock(lo=lo_r, hi=left), WallBlock(lo=right, hi=hi_r)]
    material: dict[str, Any] = {"rho0": rho0, "rheology": _mendes_dutra_law(tau0, viscosity_scale, J_solid)}
    heat_model = None
    if heat:
        material["thermal"] = {"model": "jump_ramp", "J_solid": J_solid, "J_liquid": J_liquid,
                               "T_solid": T_solid, "T_liquid": T_liquid}
        heat_model = {"conductivity": alpha * rho0 * heat_capacity, "heat_capacity": heat_capacity,
                      "initial_temperature": object_temperature, "ambient_temperature": ambient_temperature,
                      "ambient_exchange": ambient_exchange}
    obj = FluidBlock(lo=[-0.5 * w] * (dim - 1) + [0.0], hi=[0.5 * w] * (dim - 1) + [h_obj],
                     shape=_SHAPES[shape], mesh=mesh)
    return _scenario(
        "melting", dim, common, numerics,
        domain={"lo": plan_lo + [-t], "hi": plan_hi + [2 * h_obj]},
        fluid=[obj], walls=walls, material=material, heat=heat_model,
        gravity=_vec(dim, **{"xyz"[up]: -gravity}),
        dx=dx, t_end=t_end,
    )


@_register
def debris_flow(angle: float = 30.0, mass_length: PositiveFloat = 0.2, mass_height: PositiveFloat = 0.1,
                slope_length: PositiveFloat = 1.0, floor_length: PositiveFloat = 1.5, dx: PositiveFloat | None = None,
                rheology: Rheology | None = None, *, obstacle: bool = False,
                obstacle_position: float = 0.3, obstacle_width: PositiveFloat = 0.05,
                obstacle_height: PositiveFloat = 0.05, channel_width: PositiveFloat | None = None,
                heat: bool = False, mass_temperature: PositiveFloat = 1400.0,
                ground_temperature: PositiveFloat = 300.0, T_solid: PositiveFloat = 1000.0,
                T_liquid: PositiveFloat = 1300.0, J_solid: NonNegativeFloat = 1000.0,
                diffusivity: PositiveFloat | None = None, heat_capacity: PositiveFloat = 1000.0,
                ambient_exchange: NonNegativeFloat = 0.0, rho0: PositiveFloat = 2000.0,
                gravity: PositiveFloat = 9.81, dim: Literal[2, 3] = 2, t_end: PositiveFloat | None = None,
                stop_speed: PositiveFloat | None = None, **kw) -> Scenario:
    """A viscoplastic mass released on an incline runs out onto a horizontal floor.

    The incline falls at ``angle`` degrees towards +x over ``slope_length`` (along the
    slope); its toe is at ``x = 0`` on the floor's surface ``y = 0`` (``z = 0`` in 3D), so a
    particle's x is its distance past the toe (:func:`sphflow.analysis.debris_front`
    reports the run-out and the front speed). The mass, ``mass_length x mass_height``
    (across the slope), rests against a back wall at the top of the slope and is
    released at t = 0. The floor runs ``floor_length`` past the toe to an end wall; an
    optional ``obstacle`` (a wall block ``obstacle_width x obstacle_height``) stands on
    it at ``obstacle_position`` past the toe. In 3D the flume is ``channel_width`` wide
    (default the mass length) between side walls along the slope and the floor.

    Default rheology: the seed's Mendes-Dutra law, n = 0.5, J = 300, yield stress
    ``0.04 rho0 g H`` and viscosity scale ``0.003 rho0 sqrt(g H) H`` (H the mass height):
    below yield it creeps at the plateau viscosity ``(J + 1) eta_s`` (180 Pa s for the
    default 0.1 m mass), which also sets the explicit step near the sound limit. (At
    H/dx = 10 with the obstacle: yield stress 0.05 stopped the front at the obstacle,
    0.04 carried it past to 0.44 m, 0.03 with J = 1000 ran to the end wall.)
    With ``heat`` the mass is a lava: it starts at ``mass_temperature``, the ground is
    held at ``ground_temperature``, the surface loses heat to an ambient at the ground
    temperature (``ambient_exchange``), and the jump number rises from the law's J above
    ``T_liquid`` to ``J_solid`` (default 1000) below ``T_solid`` as it cools (diffusivity default
    ``0.01 H sqrt(g H)``). ``t_end`` defaults to ``30 sqrt(H / g)``; the run ends when the
    largest speed falls below ``stop_speed`` (default ``0.02 sqrt(g H)``).
    """
    if not 0.0 < angle < 90.0:
        raise ValueError(f"angle must be between 0 and 90 degrees, got {angle}")
    if mass_length > slope_length:
        raise ValueError(f"mass_length ({mass_length} m) must fit on the slope (slope_length {slope_length} m)")
    if obstacle and not 0.0 <= obstacle_position <= floor_length - obstacle_width:
        raise ValueError(f"obstacle_position ({obstacle_position} m) must put the obstacle on the floor: "
                         f"between 0 and floor_length - obstacle_width = {floor_length - obstacle_width:g} m")
    if channel_width is not None and dim != 3:
        raise ValueError("channel_width is the width of the 3D flume; pass dim=3 (2D is plane strain)")
    hm = mass_height
    dx = hm / 20 if dx is None else dx
    numerics, common = _split(kw, "debris_flow")
    t_scale = math.sqrt(hm / gravity)
    t_end = 30 * t_scale if t_end is None else t_end
    common.setdefault("output_interval", min(t_scale, t_end))
    j_liquid = 300.0
    if rheology is None:
        rheology = _mendes_dutra_law(0.04 * rho0 * gravity * hm, 0.003 * rho0 * math.sqrt(gravity * hm) * hm, j_liquid)
    elif heat:
        if rheology.model != "mendes_dutra":
            raise ValueError("debris_flow(heat=True) needs a mendes_dutra rheology (its J falls as the lava cools)")
        j_liquid = rheology.jump_number()
    drop = slope_length * math.sin(math.radians(angle))
    numerics.setdefault("reference_speed", math.sqrt(2 * gravity * (drop + hm)))
    numerics.setdefault("reference_length", hm)
    t = _layers(numerics, dx)
    up = dim - 1

    def snap(v: float) -> float:
        return _whole(v, dx)

    s_len, m_len, m_hgt, f_len = snap(slope_length), snap(mass_length), snap(hm), snap(floor_length)
    width = snap(channel_width if channel_width is not None else mass_length)
    th = math.radians(angle)
    down = (math.cos(th), -math.sin(th))  # along the slope, downhill
    normal = (math.sin(th), math.cos(th))  # out of the slope

    def point(u: float, w: float) -> tuple[float, float]:
        """Slope coordinates (u from the top of the slope, w out of it) to (x, vertical)."""
        return (down[0] * (u - s_len) + normal[0] * w, down[1] * (u - s_len) + normal[1] * w)

    across = [0.0] if dim == 3 else []
    across_hi = [width] if dim == 3 else []

    def block(cls, u0: float, w0: float, du: float, dw: float, tilt: float = -angle, **extra):
        x0, z0 = point(u0, w0) if tilt else (u0, w0)
        lo = [x0] + across + [z0]
        hi = [x0 + du] + across_hi + [z0 + dw]
        return cls(lo=lo, hi=hi, tilt=tilt, **extra)

    back_height = m_hgt + 2 * t
    ground_t = ground_temperature if heat else None
    # Walls with open space behind them inside the (box) domain are two wall thicknesses
    # deep: each particle's wall surface is the nearer face (particles.wall_surface_offsets),
    # so the fluid only meets layers whose surface is the face it flows on. The slope's
    # lowest corner lies below the floor's underside, so the floor is two deep too.
    t2 = 2 * t
    reach_back = snap(t2 * math.sin(th) + t)  # the floor reaches under the toe: no gap below the kink
    walls = [
        block(WallBlock, 0.0, -t2, s_len, t2, temperature=ground_t),  # the slope
        block(WallBlock, -t2, -t2, t2, back_height + t2),  # the back wall at its top
        block(WallBlock, -reach_back, -t2, f_len + reach_back, t2, tilt=0.0, temperature=ground_t),  # the floor
        block(WallBlock, f_len, -t2, t, t2 + m_hgt, tilt=0.0),  # end wall
    ]
    if obstacle:
        walls.append(block(WallBlock, snap(obstacle_position), 0.0, snap(obstacle_width), snap(obstacle_height),
                           tilt=0.0))
    if dim == 3:
        side = 2 * t + m_hgt
        x0, z0 = point(-t2, -t2)
        for y0 in (-t, width):
            walls.append(WallBlock(lo=[x0, y0, z0], hi=[x0 + s_len + t2, y0 + t, z0 + side + t2], tilt=-angle))
            walls.append(WallBlock(lo=[-reach_back, y0, -t2], hi=[f_len + t, y0 + t, side]))
    fluid = block(FluidBlock, 0.0, 0.0, m_len, m_hgt)
    material: dict[str, Any] = {"rho0": rho0, "rheology": rheology}
    heat_model = None
    if heat:
        material["thermal"] = {"model": "jump_ramp", "J_solid": J_solid, "J_liquid": j_liquid,
                               "T_solid": T_solid, "T_liquid": T_liquid}
        alpha = 0.01 * hm * math.sqrt(gravity * hm) if diffusivity is None else diffusivity
        heat_model = {"conductivity": alpha * rho0 * heat_capacity, "heat_capacity": heat_capacity,
                      "initial_temperature": mass_temperature, "ambient_temperature": ground_temperature,
                      "ambient_exchange": ambient_exchange}
    corners = [c for b in walls + [fluid] for c in b.corners(dim).tolist()]
    lo = [min(c[a] for c in corners) for a in range(dim)]
    hi = [max(c[a] for c in corners) for a in range(dim)]
    hi[up] = max(hi[up], point(0.0, back_height)[1]) + m_hgt
    return _scenario(
        "debris_flow", dim, {**common, "stop_speed": stop_speed or 0.02 * math.sqrt(gravity * hm)}, numerics,
        domain={"lo": lo, "hi": hi},
        fluid=[fluid], walls=walls, material=material, heat=heat_model,
        gravity=_vec(dim, **{"xyz"[up]: -gravity}),
        dx=dx, t_end=t_end,
    )
