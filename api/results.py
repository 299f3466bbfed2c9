"""Reading a run's trajectory for the service: frames, diagnostics, a preview picture, the download.

Every function here runs in a worker thread (see :mod:`api.reads`) and touches the file
only through :mod:`sphflow.trajectory`, whose locks serialise the NetCDF library and
give up after ``timeout`` seconds. A missing or broken file is answered with a
:class:`~api.errors.ServiceError` of a stable code, and the run's record says what is wrong:

* ``trajectory.missing`` (410): the run wrote frames, or had a folder, and they are gone;
* ``trajectory.not_a_file`` (500): something other than a file is in its place;
* ``trajectory.unreadable`` (500): not NetCDF, truncated, or without the variables of a trajectory;
* ``trajectory.busy`` (503, ``Retry-After``): its writer held it longer than ``timeout``.
"""

from __future__ import annotations

import contextlib
import threading
from pathlib import Path

import numpy as np
from fastapi import HTTPException

from api.errors import LimitError, ServiceError
from api.store import RunStore
from sphflow import run_status
from sphflow.engine.status import LIMIT_NAMES
from sphflow.netcdf_stream import Layout, layout
from sphflow.render import FIELDS
from sphflow.trajectory import LockTimeout, read_run

PREVIEW_FIELDS = tuple(FIELDS)
# what every trajectory holds (sphflow.trajectory): a file without them is no trajectory
TRAJECTORY_VARIABLES = frozenset({"time", "particle", "kind", "mass", "x", "y", "step", "dt"})
# matplotlib is not thread-safe either: one picture at a time
_RENDER_LOCK = threading.Lock()


def run_file(store: RunStore, run_id: str) -> tuple[dict, Path]:
    """The run's record and the path of its trajectory, or the 404/410/500 that says why there is none."""
    record = store.get(run_id)
    if record is None:
        raise HTTPException(404, f"no run {run_id}")
    path = store.trajectory(run_id)
    if not path.parent.is_dir():
        _problem(store, run_id, 410, "trajectory.missing",
                 f"the folder of run {run_id} is gone from the runs folder: its files were deleted")
    if not path.exists() and not path.is_symlink():
        if record["frames"] > 0:
            _problem(store, run_id, 410, "trajectory.missing",
                     f"run {run_id} wrote {record['frames']} frames but its trajectory file is gone (deleted)")
        later = " yet" if record["status"] in (run_status.QUEUED, run_status.RUNNING) else ""
        raise HTTPException(404, f"run {run_id} is {record['status']} and has no trajectory{later}")
    if not path.is_file():
        _problem(store, run_id, 500, "trajectory.not_a_file",
                 f"the trajectory of run {run_id} is not a regular file (a directory or another kind of file "
                 "is in its place)")
    return record, path


def _problem(store: RunStore, run_id: str, status: int, code: str, msg: str):
    store.note_file_problem(run_id, f"{code}: {msg}")
    raise ServiceError(status, code, msg)


@contextlib.contextmanager
def reading(store: RunStore, run_id: str, path: Path):
    """Turn what reading a trajectory can raise into the service's answers."""
    try:
        yield
    except LockTimeout as err:
        raise ServiceError(503, "trajectory.busy", f"run {run_id}: {err}; retry shortly",
                           {"Retry-After": "2"}) from err
    except (OSError, KeyError, ValueError, IndexError, TypeError, RuntimeError, AttributeError) as err:
        # no server path and no traceback in the answer: the kind of failure and its message
        reason = f"{type(err).__name__}: {err}".replace(str(path), path.name)
        _problem(store, run_id, 500, "trajectory.unreadable",
                 f"the trajectory file of run {run_id} cannot be read: it is not NetCDF, truncated, or lacks the "
                 f"variables of a trajectory ({reason})")


def frame(store: RunStore, run_id: str, index: int, variables: list[str] | None, timeout: float) -> dict:
    """Frame ``index`` (negative counts from the end) with the chosen per-particle variables.

    Only that frame is read from the file."""
    _, path = run_file(store, run_id)
    with reading(store, run_id, path), read_run(path, timeout) as ds:
        return _frame(ds, index, variables)


def _frame(ds, index: int, variables: list[str] | None) -> dict:
    count = ds.sizes["time"]
    if not -count <= index < count:
        raise HTTPException(404, f"frame {index} does not exist: the run has {count} frames so far (0 to {count - 1})")
    per_particle = [v for v in ds.data_vars if ds[v].dims == ("time", "particle")]
    static = [v for v in ("kind", "mass") if v in ds]
    chosen = variables or per_particle
    unknown = [v for v in chosen if v not in per_particle and v not in static]
    if unknown:
        raise LimitError(422, ["query", "variables"],
                         f"unknown variable(s) {', '.join(unknown)}; this run has {', '.join(per_particle + static)}",
                         "value_error")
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


def diagnostics(store: RunStore, run_id: str, timeout: float) -> dict:
    """The per-frame scalars (only those are read)."""
    _, path = run_file(store, run_id)
    with reading(store, run_id, path), read_run(path, timeout) as ds:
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


def preview_png(store: RunStore, run_id: str, field: str, index: int, timeout: float) -> bytes:
    """One frame drawn as ``sphflow render`` draws it, coloured by ``field``; only that frame is read."""
    from sphflow.render import frame_png

    _, path = run_file(store, run_id)
    with reading(store, run_id, path):
        with read_run(path, timeout) as ds:
            count = ds.sizes["time"]
            if not -count <= index < count:
                raise HTTPException(404, f"frame {index} does not exist: the run has {count} frames so far")
            one = ds.isel(time=[index % count]).load()
        with _RENDER_LOCK:  # drawn outside the file's lock: other reads go on meanwhile
            try:
                return frame_png(one, field)
            except ValueError as err:
                raise LimitError(422, ["query", "field"], str(err).strip("'\""), "value_error") from err


def download(store: RunStore, run_id: str, timeout: float) -> tuple[Path, Layout]:
    """What a download of the run's trajectory holds (the frames written so far), checked readable."""
    _, path = run_file(store, run_id)
    with reading(store, run_id, path):
        lay = layout(path, timeout)
        missing = sorted(TRAJECTORY_VARIABLES - {v.name for v in lay.variables})
        if missing:
            raise KeyError(f"no variable {', '.join(missing)}")
        return path, lay
