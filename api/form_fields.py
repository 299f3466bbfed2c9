"""The submit form's fields: each scene keyword with how it is entered, its default value and its unit.

A keyword the scene leaves to itself (``None``) shows the value the scene then uses, read from the
scene's default spec (``dx``, ``t_end``, the frame interval, the resolved numerics, the rheology),
or else the rule its description gives (``column_height = 2 a``). Gravity is the spec's vector,
one field per component, sent as the spec paths ``gravity.0``, ``gravity.1`` (``gravity.2``).
"""

from __future__ import annotations

import functools
import inspect
import json
import re
import types
import typing
from typing import Any

from sphflow import scenes as scene_module

#: the keywords every scene takes besides its own (sphflow.scenes._scenario)
COMMON_KEYWORDS = ("name", "t_end", "output_interval")
#: units of the scenes' own keywords, by name (the spec's fields carry theirs in their descriptions)
KEYWORD_UNITS = {"rho0": "kg/m3", "gravity": "m/s2", "body_force": "m/s2", "wall_velocity": "m/s", "angle": "deg",
                 "stop_speed": "m/s", "columns": "-", "name": "-", "dim": "-"}
_LENGTH = re.compile(r"(width|height|length|depth|size|position|radius|diameter|^dx$|_x$|_y$)")
_TEMPERATURE = re.compile(r"(temperature|^T_)")
JSON_EXAMPLE = 'JSON, e.g. {"model": "bingham", "tau0": 10, "plastic_viscosity": 0.1}'


def _kind(annotation: Any) -> tuple[str, list]:
    """How a scene keyword is entered: number, integer, bool, string, choice (with options) or json."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _kind(args[0])
    if origin is typing.Literal:
        return "choice", list(args)
    if origin in (typing.Union, types.UnionType) and len(args) == 1:
        return _kind(args[0])
    if annotation is bool:
        return "bool", [True, False]
    if annotation is int:
        return "integer", []
    if annotation is float:
        return "number", []
    if annotation is str:
        return "string", []
    return "json", []


@functools.cache
def _spec_units() -> dict[str, str]:
    """Unit of each spec and numerics field, from the ``[unit]`` of its description."""
    from sphflow.spec import Numerics, Scenario

    out = {}
    for model in (Scenario, Numerics):
        for name, field in model.model_fields.items():
            found = re.search(r"\[([^\]]+)\]", field.description or "")
            if found:
                out[name] = found.group(1)
    return out


def unit(key: str) -> str:
    if key in KEYWORD_UNITS:
        return KEYWORD_UNITS[key]
    if key in _spec_units():
        return _spec_units()[key]
    if _TEMPERATURE.search(key):
        return "K"
    if _LENGTH.search(key):
        return "m"
    return ""


@functools.cache
def _default_spec(name: str) -> dict:
    """The scene's default spec with the numerics resolved (what a run uses)."""
    from sphflow.numerics import resolve

    s = scene_module.SCENES[name]()
    resolved = json.loads(resolve(s)[0].model_dump_json())
    resolved["output_interval"] = s.frame_interval()
    return resolved


@functools.cache
def _gravity_3d(name: str) -> list[float]:
    """The scene's gravity in 3D (its spec as built, not resolved: resolving can build particles)."""
    return list(scene_module.SCENES[name](dim=3).gravity)


def _rule(name: str, key: str) -> str | None:
    """What the scene's description says a keyword defaults to, if it says."""
    doc = " ".join((inspect.getdoc(scene_module.SCENES[name]) or "").split())
    for pattern in (rf"``{key} = ([^`]+)``", rf"``{key}``[^.;]*?\(default ([^)]+)\)", rf"``{key}`` defaults to ([^.;]+)",
                    rf"default ``{key} = ([^`]+)``"):
        found = re.search(pattern, doc)
        if found:
            return found.group(1).strip()
    return None


def _resolved(name: str, key: str, spec: dict) -> Any:
    if key in spec and key not in ("gravity",):
        return spec[key]
    if key in spec.get("numerics", {}):
        return spec["numerics"][key]
    if key == "rheology":
        return spec["material"]["rheology"]
    if key == "rho0":
        return spec["material"]["rho0"]
    return None


def _shown(value: Any, kind: str) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return value if isinstance(value, str) and kind == "string" else json.dumps(value)


def scene_fields(name: str) -> list[dict]:
    """The form fields of a scene: its keywords, then the common ones it does not name itself.

    Each: key, kind, options, default (as shown), unit, and ``vector`` (gravity's components)."""
    raw = inspect.unwrap(scene_module.SCENES[name])
    hints = typing.get_type_hints(raw, include_extras=True)
    spec = _default_spec(name)
    params = [p for p in inspect.signature(raw).parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
    entries = [(p.name, hints.get(p.name, Any), p.default) for p in params]
    entries += [(k, str if k == "name" else float, name if k == "name" else None) for k in COMMON_KEYWORDS
                if k not in {e[0] for e in entries}]
    fields = []
    for key, annotation, default in entries:
        if key == "gravity":
            continue  # the vector below
        kind, options = _kind(annotation)
        if default is None:
            value = _resolved(name, key, spec)
            shown = _shown(value, kind) if value is not None else (_rule(name, key) or "set by the scene")
        else:
            shown = _shown(default, kind)
        fields.append({"key": key, "kind": kind, "options": [json.dumps(o) for o in options], "default": shown,
                       "unit": unit(key), "example": JSON_EXAMPLE if kind == "json" else ""})
    fields.append({"key": "gravity", "kind": "vector", "options": [], "unit": "m/s2", "example": "",
                   "default": json.dumps(spec["gravity"]),
                   "components": [_shown(v, "number") for v in spec["gravity"]],
                   "components_3d": [_shown(v, "number") for v in _gravity_3d(name)]})
    return fields
