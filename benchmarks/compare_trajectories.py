"""Compare two folders of recorded trajectories, file by file: did a code change alter any run?

    python benchmarks/compare_trajectories.py OLD_DIR NEW_DIR [--rtol 1e-12] [--markdown OUT.md]
        [--allow-missing]

Record each folder with the test suite of one code version (``tests/conftest.py``):

    SPHFLOW_RECORD_DIR=/tmp/rec/old python -m pytest      # in the old tree
    SPHFLOW_RECORD_DIR=/tmp/rec/new python -m pytest      # in the new tree

For every ``*.nc`` present in both folders, every variable (data variables and
coordinates: x, y, vx, density, ..., step, dt, kinetic_energy, ..., kind, mass, time,
particle) present in both is compared on its stored values (``decode_cf=False``, so
exactly the bits on disk). The difference of a variable is ``max |new - old|`` over the
whole file divided by the largest ``|value|`` of that variable in either file (NaN in
both at the same place counts as equal). When the frame counts differ, the frames both
have are compared and the file counts as differing. Global attributes are compared too
(numbers relative to their size, text exactly), except the ones in ``IGNORED_ATTRIBUTES``.

A file is *identical* when every value and attribute is bit for bit the same, *within
rtol* when its largest difference is at most ``--rtol``, else it *differs* (so does a
file with a variable or attribute on one side only, or different frame counts).
Exit status 1 when any file differs, when a file is in one folder only (unless
``--allow-missing``), or when there is nothing to compare.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import xarray as xr

# Attributes that change from one run to the next of the same code, or name the code
# rather than describe the result:
IGNORED_ATTRIBUTES = {
    "wall_time_s": "wall-clock seconds of the run: machine load, not results",
    "sphflow_version": "labels the code; a refactor may bump it without changing a number",
}
# Not ignored: ``threads`` (a different thread count changes the order of parallel
# reductions, so differences it causes are real differences in the set-up: record both
# folders with the same NUMBA_NUM_THREADS), ``title``, ``scenario`` and every counter.


def _rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max |b - a| over max |value| of either; 0 for equal arrays (NaNs in the same places)."""
    if a.dtype.kind not in "biuf" or b.dtype.kind not in "biuf":
        return 0.0 if np.array_equal(a, b) else math.inf
    a, b = a.astype(np.float64), b.astype(np.float64)
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    if np.any(nan_a != nan_b):
        return math.inf
    a, b = a[~nan_a], b[~nan_b]
    if a.size == 0:
        return 0.0
    diff = float(np.max(np.abs(b - a)))
    if diff == 0.0:
        return 0.0
    scale = max(float(np.max(np.abs(a))), float(np.max(np.abs(b))))
    return diff / scale if scale > 0 else math.inf


def _attr_diff(a, b) -> float:
    if isinstance(a, (int, float, np.number)) and isinstance(b, (int, float, np.number)):
        return _rel_diff(np.atleast_1d(np.asarray(a)), np.atleast_1d(np.asarray(b)))
    return 0.0 if np.array_equal(np.asarray(a), np.asarray(b)) else math.inf


def _scenario_without(text: str, fields: set[str]) -> str:
    """The scenario JSON with ``fields`` taken out of its output_fields."""
    spec = json.loads(text)
    spec["output_fields"] = [f for f in spec.get("output_fields", []) if f not in fields]
    return json.dumps(spec, sort_keys=True)


def compare_file(old: Path, new: Path, new_fields: set[str] = frozenset(), ignored: set[str] = frozenset()) -> dict:
    """Frames, per-variable differences and attribute differences of one pair of files.

    ``new_fields``: output fields the new code adds; their variables may be in the new
    file only, and the scenarios are compared without them in ``output_fields``."""
    with xr.open_dataset(old, decode_cf=False) as a, xr.open_dataset(new, decode_cf=False) as b:
        fa, fb = a.sizes.get("time", 0), b.sizes.get("time", 0)
        common = min(fa, fb)
        diffs, notes = {}, []
        for name in sorted(set(a.variables) | set(b.variables)):
            if name not in a.variables and name in new_fields:
                continue
            if name not in a.variables or name not in b.variables:
                notes.append(f"{name} only in {'old' if name in a.variables else 'new'}")
                continue
            va, vb = a[name], b[name]
            if "time" in va.dims and fa != fb:  # compare the frames both have
                va, vb = va.isel(time=slice(0, common)), vb.isel(time=slice(0, common))
            if va.dims != vb.dims or va.shape != vb.shape:
                notes.append(f"{name} shape {va.shape} vs {vb.shape}")
                continue
            diffs[name] = _rel_diff(va.values, vb.values)
        attr_diffs = {}
        for key in sorted((set(a.attrs) | set(b.attrs)) - set(IGNORED_ATTRIBUTES) - set(ignored)):
            if key not in a.attrs or key not in b.attrs:
                notes.append(f"attribute {key} only in {'old' if key in a.attrs else 'new'}")
            elif key == "scenario" and new_fields:
                if _scenario_without(a.attrs[key], new_fields) != _scenario_without(b.attrs[key], new_fields):
                    attr_diffs[key] = math.inf
            elif (d := _attr_diff(a.attrs[key], b.attrs[key])) != 0.0:
                attr_diffs[key] = d
    worst = max([*diffs.values(), *attr_diffs.values(), 0.0])
    if fa != fb:
        notes.append(f"frames differ: {fa} vs {fb}")
    return {"frames": (fa, fb), "diffs": diffs, "attr_diffs": attr_diffs, "notes": notes, "worst": worst}


def status(result: dict, rtol: float) -> str:
    if result["notes"] or result["worst"] > rtol:
        return "differs"
    return "identical" if result["worst"] == 0.0 else "within rtol"


def _fmt(d: float) -> str:
    return "0" if d == 0.0 else f"{d:.2e}"


def write_markdown(path: Path, results: dict, rtol: float, only: dict, summary: str) -> None:
    names = sorted({v for r in results.values() for v in r["diffs"]})
    lines = [f"# Trajectory comparison (rtol {rtol:g})", "", summary, "",
             "Ignored attributes: " + "; ".join(f"`{k}` ({why})" for k, why in IGNORED_ATTRIBUTES.items()), "",
             "| file | frames old/new | identical | status | max rel. diff | " + " | ".join(names) + " | notes |",
             "|---|---|---|---|---|" + "---|" * len(names) + "---|"]
    for f, r in results.items():
        st = status(r, rtol)
        cells = [_fmt(r["diffs"][v]) if v in r["diffs"] else "-" for v in names]
        notes = r["notes"] + [f"attr {k}: {_fmt(d)}" for k, d in r["attr_diffs"].items()]
        lines.append(f"| {f} | {r['frames'][0]}/{r['frames'][1]} | {'yes' if st == 'identical' else 'no'} | {st} | "
                     f"{_fmt(r['worst'])} | " + " | ".join(cells) + f" | {'; '.join(notes)} |")
    for side, files in only.items():
        if files:
            lines += ["", f"Only in {side}: " + ", ".join(files)]
    Path(path).write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("old_dir", type=Path)
    ap.add_argument("new_dir", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-12)
    ap.add_argument("--markdown", type=Path, help="also write a markdown table here")
    ap.add_argument("--allow-missing", action="store_true", help="files in one folder only do not fail the run")
    ap.add_argument("--new-fields", default="", help="comma-separated output fields the new code adds (their "
                    "variables may be missing in the old files; the scenarios are compared without them)")
    ap.add_argument("--ignore-attributes", default="", help="comma-separated attributes not to compare besides the "
                    "standing ones (a change of the spec's format: scenario; the new code's numerics, numerics_choice)")
    args = ap.parse_args(argv)
    for d in (args.old_dir, args.new_dir):
        if not d.is_dir():
            ap.error(f"{d} is not a folder")

    old = {p.name for p in args.old_dir.glob("*.nc")}
    new = {p.name for p in args.new_dir.glob("*.nc")}
    only = {"old": sorted(old - new), "new": sorted(new - old)}
    new_fields = {f for f in args.new_fields.split(",") if f}
    results = {}
    for name in sorted(old & new):
        ignored = {a for a in args.ignore_attributes.split(",") if a}
        r = results[name] = compare_file(args.old_dir / name, args.new_dir / name, new_fields, ignored)
        st = status(r, args.rtol)
        print(f"{name}: frames {r['frames'][0]}/{r['frames'][1]}, identical {'yes' if st == 'identical' else 'no'}, "
              f"{st}, max rel. diff {_fmt(r['worst'])}")
        nonzero = {**r["diffs"], **{f"attr {k}": d for k, d in r["attr_diffs"].items()}}
        nonzero = {k: d for k, d in nonzero.items() if d != 0.0}
        if nonzero:
            print("    " + ", ".join(f"{k} {_fmt(d)}" for k, d in sorted(nonzero.items(), key=lambda kv: -kv[1])))
        else:
            both = " (in the frames both have)" if r["frames"][0] != r["frames"][1] else ""
            print(f"    all {len(r['diffs'])} variables{both} and the attributes bit for bit equal")
        for note in r["notes"]:
            print(f"    {note}")
    for side, files in only.items():
        for f in files:
            print(f"only in {side}: {f}")
    states = [status(r, args.rtol) for r in results.values()]
    counts = {s: states.count(s) for s in ("identical", "within rtol", "differs")}
    summary = (f"{counts['identical']} files identical, {counts['within rtol']} within rtol {args.rtol:g}, "
               f"{counts['differs']} differ; {len(only['old'])} only in old, {len(only['new'])} only in new")
    print(summary)
    print("ignored attributes: " + ", ".join(IGNORED_ATTRIBUTES))
    if args.markdown:
        write_markdown(args.markdown, results, args.rtol, only, summary)
    failed = counts["differs"] > 0 or not results or (not args.allow_missing and (only["old"] or only["new"]))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
