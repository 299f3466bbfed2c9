"""CF-style NetCDF trajectories: the contract notebooks and the service rely on.

Schema (``featureType = "trajectory"``):

* dimensions ``time`` (unlimited, first) and ``particle``;
* coordinates ``time`` [s] and ``particle`` (integer id, ``cf_role = "trajectory_id"``);
* per frame ``(time, particle)``: ``x``, ``y`` (``z`` in 3D) [m], and the scenario's
  ``output_fields`` from :data:`sphflow.fields.OUTPUT_FIELDS`: ``vx``, ``vy`` (``vz``)
  [m s-1], ``density`` [kg m-3], ``pressure`` [Pa], ``viscosity`` [Pa s] (apparent
  dynamic viscosity), ``shear_rate`` [s-1] (deformation intensity ``|D|``),
  ``stress_intensity`` [Pa], ``temperature`` [K] (runs with the heat model; adiabatic
  walls carry the temperature of the fluid around them), ``vorticity`` [s-1];
* per frame ``(time,)``: ``step``, ``dt`` [s], ``kinetic_energy`` [J; J m-1 in 2D],
  ``max_speed`` [m s-1], ``viscous_iterations`` and ``viscous_residual`` (implicit viscous
  step: CG iterations per step and the largest residual over the force scale since the
  previous frame; 0 for explicit steps), ``pressure_iterations`` and ``density_error``
  (incompressible pressure solver: Jacobi iterations per step and the largest average
  density error reached since the previous frame; 0 for WCSPH), ``dt_limit`` (the time-step
  limit that governed most steps since the previous frame; ``flag_meanings`` "none sound
  viscous force thermal courant time_error"), ``dt_min`` [s] and ``dt_min_limit`` (the smallest step
  the limits set since the previous frame, and which limit set it), ``dt_mean`` [s] (the
  frame interval over the steps taken in it); ``dt`` is the last step, the one shortened to
  land on the frame time;
* per particle: ``kind`` (``flag_values`` 0, 1; ``flag_meanings`` "fluid wall") and
  ``mass`` [kg; kg m-1 in 2D, per unit depth];
* global attributes: ``featureType``, ``Conventions``, ``sphflow_version``,
  ``scenario`` (the full spec as JSON), ``status`` (running, succeeded, failed, cancelled),
  ``failure_reason``, step counts per time-step limit and the derived parameters.

Every variable carries HDF5's Fletcher-32 checksum (``fletcher32``): a read of a damaged chunk
raises instead of returning wrong numbers.

Frames are appended in batches, each under an exclusive lock on ``<file>.lock`` and
with the file closed in between, so the file is valid after every batch: a crash keeps
what was written, and a reader (holding a shared lock while it reads) can open the file
of a running, finished or failed run.

netCDF-C and HDF5 are not thread-safe (two threads reading at once can crash the
process), so every call into them made here also holds :data:`NC_LOCK`, one lock for the
whole process; :func:`file_lock` takes both, and gives up with :class:`LockTimeout`
after ``timeout`` seconds when asked to.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import threading
import time
from pathlib import Path

import netCDF4
import numpy as np
import xarray as xr

from sphflow import run_status
from sphflow.fields import KIND_MEANINGS, frame_variables
from sphflow.engine.status import LIMIT_NAMES

CONVENTIONS = "CF-1.10"
# per-frame scalars every frame dict carries besides the particle variables
FRAME_SCALARS = ("time", "step", "dt", "kinetic_energy", "max_speed", "dt_limit", "dt_min", "dt_min_limit",
                 "dt_mean", "viscous_iterations", "viscous_residual", "pressure_iterations", "density_error",
                 "compression_max", "compression_mean")

# one lock for every netCDF4 / HDF5 call in this process (re-entrant: a reader may call another)
NC_LOCK = threading.RLock()


class LockTimeout(TimeoutError):
    """A trajectory (or the NetCDF library) stayed locked longer than the caller would wait."""


@contextlib.contextmanager
def nc_lock(timeout: float | None = None):
    """Hold :data:`NC_LOCK`; ``timeout`` seconds at most (None: wait as long as it takes)."""
    if not NC_LOCK.acquire(timeout=-1 if timeout is None else max(timeout, 0.0)):
        raise LockTimeout(f"the NetCDF library was busy with other reads for over {timeout:g} s")
    try:
        yield
    finally:
        NC_LOCK.release()


@contextlib.contextmanager
def file_lock(path: str | os.PathLike, exclusive: bool, timeout: float | None = None):
    """Advisory lock on ``<path>.lock`` (writers exclusive, readers shared), then :data:`NC_LOCK`.

    With ``timeout`` both are waited for that long in all, then :class:`LockTimeout`."""
    deadline = None if timeout is None else time.monotonic() + timeout
    lock_path = f"{os.fspath(path)}.lock"
    with open(lock_path, "a+") as fh:
        mode = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
        if deadline is None:
            fcntl.flock(fh, mode)
        else:
            # flock has no timeout of its own: poll, so a reader never waits on a writer forever
            while True:
                try:
                    fcntl.flock(fh, mode | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() >= deadline:
                        raise LockTimeout(f"the trajectory stayed locked by its writer for over {timeout:g} s") \
                            from None
                    time.sleep(0.02)
        try:
            with nc_lock(None if deadline is None else deadline - time.monotonic()):
                yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class TrajectoryWriter:
    """Creates the file, appends frames in batches, and records the run's outcome."""

    def __init__(self, path, *, dim: int, fields: list[str], kind: np.ndarray, mass: np.ndarray,
                 attributes: dict, precision: str = "f8", compression: int = 0):
        self.path = Path(path)
        self.dim = dim
        self.variables = frame_variables(dim, fields)
        self.precision = precision
        self.frames_written = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        n = len(kind)
        unit_mass = "kg" if dim == 3 else "kg m-1"
        unit_energy = "J" if dim == 3 else "J m-1"
        with file_lock(self.path, exclusive=True):
            with netCDF4.Dataset(self.path, "w", format="NETCDF4") as nc:
                nc.createDimension("time", None)
                nc.createDimension("particle", n)
                t = nc.createVariable("time", "f8", ("time",), fletcher32=True)
                t.setncatts({"units": "s", "standard_name": "time", "long_name": "simulated time", "axis": "T"})
                pid = nc.createVariable("particle", "i8", ("particle",), fletcher32=True)
                pid.setncatts({"cf_role": "trajectory_id", "long_name": "particle id"})
                pid[:] = np.arange(n)
                k = nc.createVariable("kind", "i1", ("particle",), fletcher32=True)
                k.setncatts({
                    "long_name": "particle kind",
                    "flag_values": np.array(sorted(KIND_MEANINGS), dtype="i1"),
                    "flag_meanings": " ".join(KIND_MEANINGS[v] for v in sorted(KIND_MEANINGS)),
                })
                k[:] = kind.astype("i1")
                m = nc.createVariable("mass", "f8", ("particle",), fletcher32=True)
                m.setncatts({"long_name": "particle mass" + (" per unit depth" if dim == 2 else ""), "units": unit_mass})
                m[:] = mass
                for name, (long_name, units) in self.variables.items():
                    v = nc.createVariable(name, precision, ("time", "particle"), chunksizes=(1, n), fletcher32=True,
                                          zlib=compression > 0, complevel=max(compression, 1), shuffle=compression > 0)
                    v.setncatts({"long_name": long_name, "units": units})
                for name, dtype, long_name, units in (
                    ("step", "i8", "time steps taken", "1"),
                    ("dt", "f8", "last time step (shortened to land on the frame time)", "s"),
                    ("dt_min", "f8", "smallest time step the limits set since the previous frame", "s"),
                    ("dt_mean", "f8", "mean time step since the previous frame", "s"),
                    ("kinetic_energy", "f8", "kinetic energy of the fluid", unit_energy),
                    ("max_speed", "f8", "largest fluid speed", "m s-1"),
                    ("viscous_iterations", "f8",
                     "conjugate-gradient iterations per implicit viscous step since the previous frame", "1"),
                    ("viscous_residual", "f8",
                     "largest residual of the implicit viscous steps since the previous frame, over the force scale", "1"),
                    ("pressure_iterations", "f8",
                     "Jacobi iterations per incompressible pressure solve since the previous frame (0: WCSPH)", "1"),
                    ("density_error", "f8",
                     "largest average density error mean(max(rho - rho0, 0)) / rho0 reached by the incompressible "
                     "pressure solves since the previous frame (0: WCSPH)", "1"),
                    ("compression_max", "f8",
                     "largest compression max(rho_sum / rho_lattice - 1, 0) of the summation density after a step "
                     "since the previous frame (ISPH; 0: the other solvers)", "1"),
                    ("compression_mean", "f8",
                     "largest mean over the fluid of that compression after a step since the previous frame "
                     "(ISPH; 0: the other solvers)", "1"),
                ):
                    v = nc.createVariable(name, dtype, ("time",), fletcher32=True)
                    v.setncatts({"long_name": long_name, "units": units})
                for name, long_name in (
                    ("dt_limit", "time-step limit that governed most steps since the previous frame"),
                    ("dt_min_limit", "time-step limit that set dt_min"),
                ):
                    v = nc.createVariable(name, "i1", ("time",), fletcher32=True)
                    v.setncatts({
                        "long_name": long_name,
                        "flag_values": np.arange(-1, len(LIMIT_NAMES), dtype="i1"),
                        "flag_meanings": " ".join(["none", *LIMIT_NAMES]),
                    })
                nc.setncatts({
                    "featureType": "trajectory",
                    "Conventions": CONVENTIONS,
                    "status": run_status.RUNNING,
                    "failure_reason": "",
                    **_clean_attributes(attributes),
                })

    def append(self, frames: list[dict]) -> None:
        """Write a batch of frames; each is a dict of :data:`FRAME_SCALARS` and the variables."""
        if not frames:
            return
        k0 = self.frames_written
        k1 = k0 + len(frames)
        with file_lock(self.path, exclusive=True):
            with netCDF4.Dataset(self.path, "a") as nc:
                for key in FRAME_SCALARS:
                    nc[key][k0:k1] = np.array([f[key] for f in frames])
                for name in self.variables:
                    for k, f in enumerate(frames, start=k0):  # frame by frame: no stacked copy of the batch
                        nc[name][k, :] = f[name]
        self.frames_written = k1

    def finish(self, attributes: dict) -> None:
        """Record the outcome (status, failure reason, counters) in the global attributes."""
        with file_lock(self.path, exclusive=True):
            with netCDF4.Dataset(self.path, "a") as nc:
                nc.setncatts(_clean_attributes(attributes))


def _clean_attributes(attrs: dict) -> dict:
    """NetCDF attributes hold numbers, strings and 1-D arrays; encode the rest as JSON."""
    out = {}
    for k, v in attrs.items():
        if v is None:
            v = ""
        if isinstance(v, bool):
            v = int(v)
        if isinstance(v, (dict, list, tuple)):
            v = json.dumps(v)
        out[k] = v
    return out


def open_run(path: str | os.PathLike, timeout: float | None = None) -> xr.Dataset:
    """Open a trajectory (of a running, finished or failed run) fully loaded into memory.

    The file is read under a shared lock and closed again, so a writer appending to it
    in another process is never blocked for long and the returned Dataset holds no
    file handle.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no trajectory at {path}")
    with file_lock(path, exclusive=False, timeout=timeout):
        with xr.open_dataset(path, engine="netcdf4", cache=False) as ds:
            return ds.load()


@contextlib.contextmanager
def read_run(path: str | os.PathLike, timeout: float | None = None):
    """A lazily read trajectory, for taking a part of a large file (one frame, the scalars).

    The shared lock is held while the ``with`` block runs: keep it short, and load what
    you need (``ds.x.isel(time=k).values``) inside it."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no trajectory at {path}")
    with file_lock(path, exclusive=False, timeout=timeout):
        with xr.open_dataset(path, engine="netcdf4", cache=False) as ds:
            yield ds


def run_outcome(path: str | os.PathLike, timeout: float | None = None) -> dict:
    """The global attributes, the frame count and the last frame's time, without reading frames."""
    with file_lock(path, exclusive=False, timeout=timeout):
        with netCDF4.Dataset(path, "r") as nc:
            attrs = {k: nc.getncattr(k) for k in nc.ncattrs()}
            frames = len(nc.dimensions["time"])
            last = float(nc["time"][frames - 1]) if frames else 0.0
    return {"attrs": attrs, "frames": frames, "time": last}


def mark_outcome(path: str | os.PathLike, status: str, reason: str, timeout: float | None = None) -> None:
    """Set the file's ``status`` and ``failure_reason`` (a run failed by the reaper, whose writer is gone)."""
    with file_lock(path, exclusive=True, timeout=timeout):
        with netCDF4.Dataset(path, "a") as nc:
            nc.setncatts({"status": status, "failure_reason": reason})
