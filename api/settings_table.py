"""The settings that tell runs apart: specs flattened to dotted keys, the keys whose values differ.

The runs list shows the first few as columns; the comparison page shows them all, run beside run.
"""

from __future__ import annotations

import functools
import json

#: keys never shown as settings (the name has its own column)
SKIPPED = frozenset({"name"})


def flatten(spec: dict, prefix: str = "") -> dict[str, str]:
    """Dotted key -> the value as short text; lists of numbers stay one value (a vector)."""
    out: dict[str, str] = {}
    for key, value in spec.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, path + "."))
        elif isinstance(value, list) and any(isinstance(v, (dict, list)) for v in value):
            out.update(flatten({str(i): v for i, v in enumerate(value)}, path + "."))
        else:
            out[path] = _text(value)
    return out


def _text(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    if value is None:
        return "–"
    return value if isinstance(value, str) else json.dumps(value)


def differing(flat: list[dict[str, str]]) -> list[str]:
    """The keys whose value is not the same in every run (absent counts as a value), shallow keys first."""
    if len(flat) < 2:
        return []
    keys = set().union(*flat) - SKIPPED
    out = [k for k in keys if len({f.get(k, "–") for f in flat}) > 1]
    return sorted(out, key=lambda k: (k.count("."), k))


@functools.lru_cache(maxsize=4096)
def flat_spec(spec_json: str) -> dict[str, str]:
    """A stored spec (JSON text, never changed once stored) flattened, kept for the next page."""
    return flatten(json.loads(spec_json))


def table(specs: list[str], columns: int | None = None) -> tuple[list[str], list[dict[str, str]], int]:
    """(the differing keys shown, each run's flattened spec, how many more differ than are shown),
    from the specs as stored (JSON text)."""
    flat = [flat_spec(s) for s in specs]
    keys = differing(flat)
    shown = keys if columns is None else keys[:columns]
    return shown, flat, len(keys) - len(shown)
