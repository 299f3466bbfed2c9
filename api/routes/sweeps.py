"""Sweep endpoints: submit a grid of runs, follow it, fetch the combined summary."""

from fastapi import APIRouter, Response

# the endpoint keeps the name submit_sweep: FastAPI derives its operationId from it
from api.admission import submit_sweep as admit_and_queue
from api.deps import StoreDep, SettingsDep, SweepId, Writes, sweep_or_404
from api.models import Sweep, SweepRequest
from sphflow.sweeps import combine, summarise_run

router = APIRouter(tags=["sweeps"])


@router.post("/sweeps", status_code=202, response_model=Sweep, dependencies=Writes,
             responses={401: {"description": "token missing or wrong"}, 429: {"description": "queue full"}})
def submit_sweep(body: SweepRequest, response: Response, settings: SettingsDep, store: StoreDep):
    """One run per grid point of a base scenario; the combined summary at /sweeps/{id}/summary.nc."""
    sweep_id = admit_and_queue(settings, store, body)
    response.headers["Location"] = f"/sweeps/{sweep_id}"
    return Sweep.from_record(store.get_sweep(sweep_id))


@router.get("/sweeps/{sweep_id}", response_model=Sweep, responses={404: {"description": "no sweep"}})
def get_sweep(sweep_id: SweepId, store: StoreDep):
    """The sweep's runs and how many are in each status."""
    return Sweep.from_record(sweep_or_404(store, sweep_id))


@router.get("/sweeps/{sweep_id}/summary.nc", response_class=Response,
            responses={200: {"content": {"application/x-netcdf": {}}}, 404: {"description": "no sweep"}})
def sweep_summary(sweep_id: SweepId, store: StoreDep):
    """The combined summary (xarray Dataset as NetCDF), swept parameters as dimensions; NaN where not run yet."""
    sw = sweep_or_404(store, sweep_id)
    rows = []
    for r in sw["runs"]:
        path = store.trajectory(r["id"])
        try:
            row = summarise_run(path, r["wall_time"], r["failure_reason"]) if path.exists() else None
        except Exception:  # noqa: BLE001 - a point whose file is unreadable is reported as not run
            row = None
        if row is not None:
            row["status"] = r["status"]
        rows.append(row)
    ds = combine(sw["grid"], rows, {"sweep_id": sweep_id, "points": sw["points"]})
    return Response(ds.to_netcdf(engine="netcdf4"), media_type="application/x-netcdf")
