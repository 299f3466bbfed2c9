"""Result endpoints of a run: the trajectory file, one frame, the diagnostics, a preview picture."""

from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, Path, Query, Response
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from api import results
from api.deps import RunId, StoreDep, record_or_404, trajectory_or_404
from api.errors import LimitError
from api.models import Diagnostics, Frame

router = APIRouter(tags=["results"])


@router.get("/runs/{run_id}/trajectory.nc", response_class=FileResponse,
            responses={200: {"content": {"application/x-netcdf": {}}}, 404: {"description": "no file yet"}})
def trajectory(run_id: RunId, store: StoreDep):
    """The NetCDF trajectory; while the run goes, a valid file of the frames so far."""
    path = trajectory_or_404(store, record_or_404(store, run_id))
    copy = results.snapshot(path)
    return FileResponse(copy, media_type="application/x-netcdf", filename=f"{run_id}.nc",
                        background=BackgroundTask(copy.unlink, missing_ok=True))


@router.get("/runs/{run_id}/frames/{k}", response_model=Frame,
            responses={404: {"description": "no such run or frame"}})
def get_frame(run_id: RunId, store: StoreDep,
              k: Annotated[int, Path(ge=-10**6, le=10**6,
                                     description="Frame index; negative counts from the end.")],
              variables: Annotated[str | None, Query(max_length=500, description="Comma-separated variables "
                                                     "(e.g. x,y,vx,viscosity); default all.")] = None):
    """One frame's per-particle variables as JSON."""
    path = trajectory_or_404(store, record_or_404(store, run_id))
    chosen = [v.strip() for v in variables.split(",") if v.strip()] if variables else None
    try:
        return results.frame(path, k, chosen)
    except IndexError as err:
        raise HTTPException(404, str(err)) from err
    except KeyError as err:
        raise LimitError(422, ["query", "variables"], str(err).strip("'\""), "value_error") from err


@router.get("/runs/{run_id}/diagnostics", response_model=Diagnostics,
            responses={404: {"description": "no such run or no file yet"}})
def get_diagnostics(run_id: RunId, store: StoreDep):
    """Time series per frame: kinetic energy, largest speed, time step and the limit that set it."""
    return results.diagnostics(trajectory_or_404(store, record_or_404(store, run_id)))


@router.get("/runs/{run_id}/preview.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}, 404: {"description": "no such run or frame"}})
def preview(run_id: RunId, store: StoreDep,
            field: Annotated[Literal[results.PREVIEW_FIELDS], Query(description="Colour by this field.")] = "speed",
            k: Annotated[int, Query(ge=-10**6, le=10**6, description="Frame index; default the last.")] = -1):
    """A picture of one frame (default the last) coloured by a field."""
    path = trajectory_or_404(store, record_or_404(store, run_id))
    try:
        png = results.preview_png(path, field, k)
    except IndexError as err:
        raise HTTPException(404, str(err)) from err
    except ValueError as err:
        raise LimitError(422, ["query", "field"], str(err).strip("'\""), "value_error") from err
    return Response(png, media_type="image/png")
