"""Parameter sweeps: one run per point of a grid of overrides, summarised as one Dataset.

    ds = sphflow.sweep("slump", {"rheology.tau0": [50, 100, 200], "dx": [0.01, 0.005]})
    ds.steps.sel(dx=0.005)            # dimensions are the swept parameters

The base is a scene name (plain keys are scene keywords, dotted keys spec paths, as in
:mod:`sphflow.overrides`) or a :class:`Scenario` / spec dict (every key a spec path).
Points run one after another in this process, or on a Dask cluster with ``client``.
"""

from __future__ import annotations

import itertools
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from sphflow.fields import fluid_mask
from sphflow.overrides import from_scene, with_paths
from sphflow.spec import Scenario

# per-point summary variables: name -> (long name, units)
SUMMARY_VARIABLES = {
    "steps": ("time steps taken", "1"),
    "wall_time_s": ("wall time of the run", "s"),
    "sim_time_s": ("simulated time reached", "s"),
    "frames": ("frames written", "1"),
    "particles": ("particles (fluid and wall)", "1"),
    "smallest_dt_s": ("smallest time step", "s"),
    "final_kinetic_energy": ("kinetic energy of the fluid at the last frame", "J (J m-1 in 2D)"),
    "final_max_speed": ("largest fluid speed at the last frame", "m s-1"),
    "max_density_deviation": ("largest |rho / rho0 - 1| of the fluid over all frames", "1"),
}


def grid_points(grid: dict[str, list]) -> list[dict[str, Any]]:
    """Every combination of the grid's values, the first key varying slowest."""
    if not grid:
        raise ValueError("grid: at least one parameter with a list of values is needed")
    for key, values in grid.items():
        if not isinstance(values, (list, tuple)) or len(values) == 0:
            raise ValueError(f"grid.{key}: a non-empty list of values is needed")
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def point_scenario(base: str | Scenario | dict, point: dict[str, Any], base_overrides: dict | None = None) -> Scenario:
    """The scenario of one sweep point."""
    if isinstance(base, str):
        return from_scene(base, {**(base_overrides or {}), **point})
    return with_paths(base, {**(base_overrides or {}), **point})


def summarise_run(path: str | Path, wall_time: float, error: str = "", timeout: float | None = None) -> dict:
    """The summary row of one finished, failed or cancelled run from its trajectory (locks waited for
    at most ``timeout`` seconds)."""
    from sphflow.trajectory import open_run

    ds = open_run(path, timeout)
    a = ds.attrs
    spec = Scenario.model_validate_json(a["scenario"])
    fluid = fluid_mask(ds)
    frames = int(ds.sizes["time"])
    density = ds.density.values[:, fluid] if "density" in ds and frames else np.full((1, 1), spec.material.rho0)

    def last(v: str) -> float:
        return float(ds[v].values[-1]) if frames else math.nan

    # a running run has no counters yet (they are written when it ends): NaN
    return {
        "status": a["status"],
        "failure_reason": a.get("failure_reason", "") or error,
        "steps": float(a.get("steps", math.nan)),
        "wall_time_s": float(wall_time),
        "sim_time_s": last("time"),
        "frames": frames,
        "particles": int(ds.sizes["particle"]),
        "smallest_dt_s": float(a.get("smallest_dt_s", math.nan)),
        "final_kinetic_energy": last("kinetic_energy"),
        "final_max_speed": last("max_speed"),
        "max_density_deviation": float(np.abs(density / spec.material.rho0 - 1.0).max()),
    }


def run_point(spec_json: str, output: str | None = None) -> dict:
    """Run one point (in this process or on a Dask worker); return its summary row."""
    from sphflow.runner import SimulationError, run

    with tempfile.TemporaryDirectory(prefix="sphflow-sweep-") as tmp:
        path = Path(output) if output else Path(tmp) / "trajectory.nc"
        t0 = time.perf_counter()
        error = ""
        try:
            run(spec_json, output=path)
        except SimulationError as err:
            error = err.reason
        return summarise_run(path, time.perf_counter() - t0, error)


def combine(grid: dict[str, list], rows: list[dict], attrs: dict | None = None) -> xr.Dataset:
    """Summary rows (in :func:`grid_points` order) as a Dataset with the swept parameters as dimensions."""
    dims = list(grid)
    shape = tuple(len(grid[k]) for k in grid)
    # a coordinate of mixed types (e.g. 1 and "1e-3") cannot be written to NetCDF: use text
    coords = {k: list(v) if len({type(x) for x in v}) == 1 else [str(x) for x in v] for k, v in grid.items()}
    data = {}
    for name, (long_name, units) in SUMMARY_VARIABLES.items():
        values = np.array([r[name] if r is not None else math.nan for r in rows], dtype=float).reshape(shape)
        data[name] = (dims, values, {"long_name": long_name, "units": units})
    for name in ("status", "failure_reason"):
        values = np.array([r[name] if r is not None else "" for r in rows], dtype=object).reshape(shape)
        data[name] = (dims, values, {"long_name": "run " + name.replace("_", " ")})
    return xr.Dataset(data, coords=coords, attrs=attrs or {})


def sweep(base: str | Scenario | dict, grid: dict[str, list], *, overrides: dict | None = None,
          client=None, output_dir: str | Path | None = None) -> xr.Dataset:
    """Run every point of ``grid`` on ``base``; return the summary Dataset.

    ``grid`` maps an override key to its list of values; ``overrides`` apply to every
    point. With ``client`` (a ``distributed.Client``) the points run on that cluster;
    with ``output_dir`` each point's trajectory is kept there as ``point-<k>.nc``.
    Every point's scenario is validated before any runs.
    """
    points = grid_points(grid)
    specs = [point_scenario(base, p, overrides).model_dump_json() for p in points]
    outputs = [None] * len(specs)
    if output_dir is not None:
        Path(output_dir).mkdir(parents=True, exist_ok=True)
        outputs = [str(Path(output_dir).resolve() / f"point-{k}.nc") for k in range(len(specs))]
    if client is None:
        rows = [run_point(s, o) for s, o in zip(specs, outputs)]
    else:
        futures = client.map(run_point, specs, outputs, pure=False)
        rows = client.gather(futures)
    base_name = base if isinstance(base, str) else "scenario"
    return combine(grid, rows, {"base": base_name, "points": len(points)})
