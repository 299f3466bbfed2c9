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
import stat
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


def signature(path: Path) -> str:
    """The file as it is now (kind, inode, size, mtime): a problem found in it stands until this changes."""
    try:
        st = path.stat()
    except OSError:
        return "absent"
    return f"{stat.S_IFMT(st.st_mode)}:{st.st_ino}:{st.st_size}:{st.st_mtime_ns}"


def _problem(store: RunStore, run_id: str, status: int, code: str, msg: str):
    store.note_file_problem(run_id, f"{code}: {msg}", signature(store.trajectory(run_id)))
    raise ServiceError(status, code, msg)


def recheck(store: RunStore, run_id: str, timeout: float) -> None:
    """Recompute the record's ``file_problem`` when the file changed since it was last found (an ended
    run's, or any run's with a problem): the file's presence, kind and header are checked again."""
    record = store.get(run_id)
    if record is None or (record["status"] not in run_status.FINAL and not record["file_problem"]):
        return
    path = store.trajectory(run_id)
    now = signature(path)
    if now == record.get("file_sig", ""):
        return
    store.note_file_problem(run_id, "", now)
    try:
        _, path = run_file(store, run_id)
        with reading(store, run_id, path):
            _check_layout(layout(path, timeout))
    except ServiceError as err:
        if err.code == "trajectory.busy":  # no answer now: look again next time
            store.note_file_problem(run_id, "", "")
    except HTTPException:  # no file and none expected (a run that ended before its first frame)
        pass


def _check_layout(lay: Layout) -> None:
    missing = sorted(TRAJECTORY_VARIABLES - {v.name for v in lay.variables})
    if missing:
        raise KeyError(f"no variable {', '.join(missing)}")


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
        if "HDF error" in reason:  # what netCDF-C says of a chunk whose checksum fails (every variable has one)
            reason += ": a chunk is damaged (its Fletcher-32 checksum or the structure around it fails)"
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


def diagnostics(store: RunStore, run_id: str, timeout: float, since: int = 0) -> dict:
    """The per-frame scalars from frame ``since`` on (only those are read), and what the file holds."""
    _, path = run_file(store, run_id)
    with reading(store, run_id, path), read_run(path, timeout) as ds:
        return _diagnostics(ds, since)


#: per-frame scalars served besides time, step, dt and the limits (those the file has)
SERIES = ("kinetic_energy", "max_speed", "dt_min", "dt_mean", "viscous_iterations", "viscous_residual",
          "pressure_iterations", "density_error")


def _diagnostics(ds, since: int = 0) -> dict:
    names = ["none", *LIMIT_NAMES]
    count = ds.sizes["time"]
    part = ds.isel(time=slice(min(max(since, 0), count), None))

    def limits(v: str) -> list[str]:
        if v not in part:
            return ["none"] * part.sizes["time"]
        return [names[i + 1] for i in part[v].values.astype(int)]

    out = {
        "start": count - part.sizes["time"], "frames": count, "dim": 3 if "z" in ds else 2,
        "variables": [v for v in ds.data_vars if ds[v].dims == ("time", "particle")],
        "time": part.time.values.tolist(), "step": part.step.values.astype(int).tolist(), "dt": part.dt.values.tolist(),
        "dt_limit": limits("dt_limit"), "dt_min_limit": limits("dt_min_limit"),
        "steps_limited_by": {n: int(ds.attrs.get(f"steps_limited_by_{n}", 0)) for n in LIMIT_NAMES},
    }
    for v in SERIES:
        out[v] = part[v].values.astype(float).tolist() if v in part else None
    return out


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
    """What a download of the run's trajectory holds (the frames written so far), checked readable and
    its checksums verified (:func:`verify`) before the answer starts."""
    record, path = run_file(store, run_id)
    with reading(store, run_id, path):
        lay = layout(path, timeout)
        _check_layout(lay)
        verify(path, timeout, growing=record["status"] not in run_status.FINAL)
        return path, lay


#: path -> (the file's signature when verified, its inode, frames verified); a process-wide cache
_VERIFIED: dict[str, tuple[str, int, int]] = {}
_VERIFIED_LOCK = threading.Lock()


def verify(path: Path, timeout: float, growing: bool = False) -> None:
    """Read every chunk of the file once, so HDF5 checks its checksum; raises on a damaged one.

    A file unchanged since it was verified is not read again; a running run's file (``growing``,
    frames only appended) has only its new frames read. The lock is taken per batch of frames."""
    import netCDF4

    from sphflow.netcdf_stream import BATCH_BYTES
    from sphflow.trajectory import file_lock

    key, sig = str(path), signature(path)
    inode = path.stat().st_ino
    with _VERIFIED_LOCK:
        seen = _VERIFIED.get(key)
    if seen is not None and seen[0] == sig:
        return
    start = seen[2] if seen is not None and growing and seen[1] == inode else 0
    with file_lock(path, exclusive=False, timeout=timeout), netCDF4.Dataset(path, "r") as nc:
        frames = len(nc.dimensions["time"])
        per_frame = [v for v in nc.variables if nc[v].dimensions[:1] == ("time",)]
        if start == 0:
            for v in nc.variables:
                if v not in per_frame:
                    nc[v][...]
        width = sum(int(np.prod(nc[v].shape[1:], dtype=np.int64)) * nc[v].dtype.itemsize for v in per_frame)
    step = max(1, BATCH_BYTES // max(width, 1))
    for k in range(start, frames, step):
        with file_lock(path, exclusive=False, timeout=timeout), netCDF4.Dataset(path, "r") as nc:
            for v in per_frame:
                nc[v][k:k + step]
    with _VERIFIED_LOCK:
        _VERIFIED[key] = (sig, inode, frames)
