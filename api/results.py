"""Reading a run's trajectory for the service: snapshots, frames, diagnostics, a preview picture."""

from __future__ import annotations

import shutil
import uuid
from pathlib import Path

import numpy as np

from sphflow.integrator import LIMIT_NAMES
from sphflow.render import FIELDS
from sphflow.trajectory import file_lock, read_run

PREVIEW_FIELDS = tuple(FIELDS)


def snapshot(path: Path) -> Path:
    """A consistent copy of a trajectory, taken under the file's shared lock.

    The writer appends whole batches under the exclusive lock, so the copy is a valid
    file holding every frame written so far, even while the run goes on."""
    copy = path.with_name(f".snapshot-{uuid.uuid4().hex}.nc")
    try:
        with file_lock(path, exclusive=False):
            shutil.copyfile(path, copy)
    except BaseException:
        copy.unlink(missing_ok=True)  # e.g. a full disk: leave no partial copy behind
        raise
    return copy


def frame(path: Path, index: int, variables: list[str] | None) -> dict:
    """Frame ``index`` (negative counts from the end) with the chosen per-particle variables.

    Only that frame is read from the file."""
    with read_run(path) as ds:
        return _frame(ds, index, variables)


def _frame(ds, index: int, variables: list[str] | None) -> dict:
    count = ds.sizes["time"]
    if not -count <= index < count:
        raise IndexError(f"frame {index} does not exist: the run has {count} frames so far (0 to {count - 1})")
    per_particle = [v for v in ds.data_vars if ds[v].dims == ("time", "particle")]
    static = [v for v in ("kind", "mass") if v in ds]
    chosen = variables or per_particle
    unknown = [v for v in chosen if v not in per_particle and v not in static]
    if unknown:
        raise KeyError(f"unknown variable(s) {', '.join(unknown)}; this run has {', '.join(per_particle + static)}")
    k = index % count
    out = {}
    for v in chosen:
        values = ds[v].values if v in static else ds[v].isel(time=k).values  # that frame only
        out[v] = values.astype(float).tolist()
    return {
        "index": k, "time": float(ds.time.values[k]), "step": int(ds.step.values[k]),
        "particles": ds.sizes["particle"], "variables": out,
        "units": {v: ds[v].attrs.get("units", "1") for v in chosen},
    }


def diagnostics(path: Path) -> dict:
    """The per-frame scalars (only those are read)."""
    with read_run(path) as ds:
        return _diagnostics(ds)


def _diagnostics(ds) -> dict:
    names = ["none", *LIMIT_NAMES]
    limit = ds.dt_limit.values.astype(int) if "dt_limit" in ds else np.full(ds.sizes["time"], -1)
    return {
        "time": ds.time.values.tolist(), "step": ds.step.values.astype(int).tolist(), "dt": ds.dt.values.tolist(),
        "dt_limit": [names[i + 1] for i in limit],
        "kinetic_energy": ds.kinetic_energy.values.tolist(), "max_speed": ds.max_speed.values.tolist(),
        "steps_limited_by": {n: int(ds.attrs.get(f"steps_limited_by_{n}", 0)) for n in LIMIT_NAMES},
    }


def preview_png(path: Path, field: str = "speed", index: int = -1) -> bytes:
    """One frame drawn as ``sphflow render`` draws it, coloured by ``field``; only that frame is read."""
    from sphflow.render import frame_png

    with read_run(path) as ds:
        count = ds.sizes["time"]
        if not -count <= index < count:
            raise IndexError(f"frame {index} does not exist: the run has {count} frames so far")
        frame = ds.isel(time=[index % count]).load()
    return frame_png(frame, field)
