"""Sweep endpoints: submit a grid of runs, follow it, fetch the combined summary."""

from fastapi import APIRouter, Request, Response

from api import reads
# the endpoint keeps the name submit_sweep: FastAPI derives its operationId from it
from api.admission import submit_sweep as admit_and_queue
from api.deps import Reads, SettingsDep, StoreDep, SweepId, Writes, sweep_or_404
from api.models import Sweep, SweepMetrics, SweepRequest
from api.store import RunStore
from sphflow.sweeps import combine, summarise_run
from sphflow.trajectory import LockTimeout, nc_lock

router = APIRouter(tags=["sweeps"])


@router.post("/sweeps", status_code=202, response_model=Sweep, dependencies=Writes,
             responses={401: {"description": "token missing or wrong"}, 429: {"description": "queue full"}})
def submit_sweep(body: SweepRequest, response: Response, settings: SettingsDep, store: StoreDep):
    """One run per grid point of a base scenario; the combined summary at /sweeps/{id}/summary.nc."""
    sweep_id = admit_and_queue(settings, store, body)
    response.headers["Location"] = f"/sweeps/{sweep_id}"
    return Sweep.from_record(store.get_sweep(sweep_id))


@router.get("/sweeps/{sweep_id}", response_model=Sweep, dependencies=Reads,
            responses={404: {"description": "no sweep"}})
def get_sweep(sweep_id: SweepId, store: StoreDep):
    """The sweep's runs and how many are in each status."""
    return Sweep.from_record(sweep_or_404(store, sweep_id))


def _summary(store: RunStore, sweep_id: str, timeout: float) -> bytes:
    sw = sweep_or_404(store, sweep_id)
    rows = []
    for r in sw["runs"]:
        path = store.trajectory(r["id"])
        try:
            row = summarise_run(path, r["wall_time"], r["failure_reason"], timeout) if path.is_file() else None
        except LockTimeout:
            raise
        except Exception:  # noqa: BLE001 - a point whose file is unreadable is reported as not run
            row = None
        if row is not None:
            row["status"] = r["status"]
        rows.append(row)
    ds = combine(sw["grid"], rows, {"sweep_id": sweep_id, "points": sw["points"]})
    with nc_lock(timeout):  # written in memory, by the same NetCDF library
        return ds.to_netcdf(engine="netcdf4")


@router.get("/sweeps/{sweep_id}/summary.nc", response_class=Response, dependencies=Reads,
            responses={200: {"content": {"application/x-netcdf": {}}}, 404: {"description": "no sweep"},
                       503: {"description": "a file stayed locked (Retry-After)"}})
async def sweep_summary(sweep_id: SweepId, store: StoreDep, request: Request):
    """The combined summary (xarray Dataset as NetCDF), swept parameters as dimensions; NaN where not run yet."""
    from api.errors import ServiceError

    try:
        data = await reads.off_thread(request, _summary, store, sweep_id, request.app.state.settings.read_timeout_s)
    except LockTimeout as err:
        raise ServiceError(503, "trajectory.busy", f"{err}; retry shortly", {"Retry-After": "2"}) from err
    return Response(data, media_type="application/x-netcdf")


#: metric -> its meaning and unit (from the record, and the file's per-frame scalars)
METRICS = {"final_kinetic_energy": "kinetic energy at the last frame [J, J/m in 2D]",
           "final_max_speed": "largest fluid speed at the last frame [m/s]",
           "peak_max_speed": "largest fluid speed over all frames [m/s]",
           "smallest_dt_s": "smallest time step the limits set [s]",
           "steps": "time steps taken [1]", "frames": "frames written [1]",
           "sim_time_s": "simulated time reached [s]", "wall_time_s": "wall time [s]"}


def _point_metrics(store: RunStore, r: dict, timeout: float) -> dict:
    import numpy as np

    from sphflow.trajectory import read_run

    out = dict.fromkeys(METRICS)
    out.update(steps=r["steps"], frames=r["frames"], sim_time_s=r["sim_time"], wall_time_s=r["wall_time"])
    path = store.trajectory(r["id"])
    if r["frames"] > 0 and path.is_file():
        try:
            with read_run(path, timeout) as ds:
                ke, speed = ds.kinetic_energy.values, ds.max_speed.values
                dt_min = ds.dt_min.values if "dt_min" in ds else ds.dt.values
            out.update(final_kinetic_energy=float(ke[-1]), final_max_speed=float(speed[-1]),
                       peak_max_speed=float(np.nanmax(speed)), smallest_dt_s=float(np.nanmin(dt_min)))
        except LockTimeout:
            raise
        except Exception:  # noqa: BLE001 - a point whose file is unreadable has no file metrics
            pass
    return {k: (None if v is None or v != v else float(v)) for k, v in out.items()}


def _metrics(store: RunStore, sweep_id: str, timeout: float) -> dict:
    from sphflow.sweeps import grid_points

    sw = sweep_or_404(store, sweep_id)
    points = [{"index": i, "values": values, "run": r["id"], "status": r["status"],
               "metrics": _point_metrics(store, r, timeout)}
              for i, (values, r) in enumerate(zip(grid_points(sw["grid"]), sw["runs"]))]
    return {"id": sweep_id, "grid": sw["grid"], "metrics": METRICS, "points": points}


@router.get("/sweeps/{sweep_id}/metrics", response_model=SweepMetrics, dependencies=Reads,
            responses={404: {"description": "no sweep"}, 503: {"description": "a file stayed locked (Retry-After)"}})
async def sweep_metrics(sweep_id: SweepId, store: StoreDep, request: Request):
    """Summary metrics of every point as JSON (the dashboard's sweep plot), from the per-frame scalars only."""
    from api.errors import ServiceError

    try:
        return await reads.off_thread(request, _metrics, store, sweep_id, request.app.state.settings.read_timeout_s)
    except LockTimeout as err:
        raise ServiceError(503, "trajectory.busy", f"{err}; retry shortly", {"Retry-After": "2"}) from err
