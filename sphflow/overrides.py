"""Scenarios from a built-in scene or a spec, with parameter overrides (CLI, service, sweeps).

A plain key (``dx``) is a keyword of the scene function, so the scene is rebuilt with it;
a dotted key (``numerics.cfl``, ``material.rheology.J``) is a path into the resulting
spec. For a full spec every key is a path. The result is validated as a whole, so a bad
value is refused with the field and the reason.
"""

from __future__ import annotations

import functools
import inspect
import json
from typing import Annotated, Any, Literal

from pydantic import TypeAdapter, ValidationError

from sphflow import scenes as scene_module
from sphflow.spec import FLAT_PRESSURE_KEYS, PRESSURE_METHODS, ISPHPressure, Numerics, Scenario


class OverrideError(ValueError):
    """An override key that names no parameter; ``key`` is the offending key."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"{key}: {reason}")
        self.key, self.reason = key, reason


def scene_keywords(scene: str) -> set[str]:
    """The plain override keys a scene takes: its own parameters, numerics fields, common fields."""
    fn = scene_module.SCENES[scene]
    own = {p for p, v in inspect.signature(fn).parameters.items() if v.kind is not inspect.Parameter.VAR_KEYWORD}
    return own | scene_module._NUMERICS_FIELDS | scene_module._COMMON


def set_path(spec: dict, dotted: str, value: Any) -> None:
    """Set ``spec[a][b][c] = value`` for ``dotted = "a.b.c"`` (list items by index)."""
    node = spec
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = _child(node, part, dotted)
        if not isinstance(node, (dict, list)):
            raise OverrideError(dotted, f"{part!r} is a value, not a section of the spec")
    last = parts[-1]
    if isinstance(node, list):
        node[_index(node, last, dotted)] = value
    else:
        node[last] = value


def _index(node: list, part: str, dotted: str) -> int:
    if not part.lstrip("-").isdigit() or not -len(node) <= int(part) < len(node):
        raise OverrideError(dotted, f"{part!r} is not an index of a list of {len(node)}")
    return int(part)


def _child(node, part: str, dotted: str):
    if isinstance(node, list):
        return node[_index(node, part, dotted)]
    return node.setdefault(part, {})


@functools.cache
def _field_adapter(key: str) -> TypeAdapter | None:
    if key in FLAT_PRESSURE_KEYS:  # the shorthand for the pressure union's solver and settings
        name = FLAT_PRESSURE_KEYS[key]
        if name == "solver":
            return TypeAdapter(Literal[tuple(PRESSURE_METHODS)])
        info = ISPHPressure.model_fields[name]
        return TypeAdapter(Annotated[info.annotation, *info.metadata] if info.metadata else info.annotation)
    for model in (Scenario, Numerics):
        if key in model.model_fields:
            info = model.model_fields[key]
            return TypeAdapter(Annotated[info.annotation, *info.metadata] if info.metadata else info.annotation)
    return None


def check_spec_keyword(key: str, value: Any) -> None:
    """A scene keyword that is also a spec field (dx, t_end, cfl, ...) must be valid for that field.

    Checked before the scene runs, so a value the scene would turn into nonsense
    elsewhere (dx = 1e308 makes an infinite wall) is refused naming the keyword."""
    adapter = _field_adapter(key)
    if adapter is None or value is None:
        return
    try:
        adapter.validate_python(value, strict=True)
    except ValidationError as err:
        raise OverrideError(key, "; ".join(e["msg"] for e in err.errors())) from None


def from_scene(scene: str, overrides: dict[str, Any] | None = None) -> Scenario:
    """A built-in scene with keyword overrides (plain keys) and spec-path overrides (dotted)."""
    overrides = overrides or {}
    if scene not in scene_module.SCENES:
        raise KeyError(f"unknown scene {scene!r}; built-in scenes: {', '.join(scene_module.SCENES)}")
    keywords = {k: v for k, v in overrides.items() if "." not in k}
    allowed = scene_keywords(scene)
    for key in keywords:
        if key not in allowed:
            raise OverrideError(key, f"not a parameter of the {scene} scene; it takes {', '.join(sorted(allowed))}")
        check_spec_keyword(key, keywords[key])
    scenario = scene_module.build(scene, **keywords)
    paths = {k: v for k, v in overrides.items() if "." in k}
    return with_paths(scenario, paths) if paths else scenario


def with_paths(scenario: Scenario | dict, overrides: dict[str, Any]) -> Scenario:
    """A copy of ``scenario`` with every key of ``overrides`` a dotted path into the spec."""
    # a deep copy as plain JSON data, so the caller's spec is never changed
    spec = json.loads(scenario.model_dump_json() if isinstance(scenario, Scenario) else json.dumps(scenario))
    for key, value in overrides.items():
        set_path(spec, key, value)
    return Scenario.model_validate(spec)
