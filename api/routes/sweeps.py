"""Sweep endpoints: submit a grid of runs, follow it, fetch the combined summary."""

from fastapi import APIRouter, Request, Response

from api import reads
# the endpoint keeps the name submit_sweep: FastAPI derives its operationId from it
from api.admission import submit_sweep as admit_and_queue
from api.deps import Reads, SettingsDep, StoreDep, SweepId, Writes, sweep_or_404
from api.models import Sweep, SweepRequest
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
