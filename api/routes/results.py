"""Result endpoints of a run: the trajectory file, one frame, the diagnostics, a preview picture.

They read files off the event loop through :mod:`api.reads` (a few threads, a timeout),
and answer a missing or broken file with the codes of :mod:`api.results`.
"""

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.responses import StreamingResponse

from api import reads, results
from api.deps import Reads, RunId, StoreDep
from api.models import Diagnostics, Frame
from sphflow.netcdf_stream import stream

router = APIRouter(tags=["results"], dependencies=Reads)

_FILE_ERRORS = {404: {"description": "no such run, no file yet or no such frame"},
                410: {"description": "the run's file was deleted (code trajectory.missing)"},
                500: {"description": "the run's file is broken (code trajectory.unreadable or trajectory.not_a_file)"},
                503: {"description": "the file stayed locked, or every read slot busy (Retry-After)"}}


@router.get("/runs/{run_id}/trajectory.nc", response_class=StreamingResponse,
            responses={200: {"content": {"application/x-netcdf": {}}}, **_FILE_ERRORS})
async def trajectory(run_id: RunId, store: StoreDep, request: Request):
    """The NetCDF trajectory of the frames written when the download begins (also while the run goes).

    Streamed in the NetCDF 64-bit data format (CDF-5), which xarray and netCDF4 open like
    the stored file; no copy is made on the server."""
    timeout = request.app.state.settings.read_timeout_s
    path, lay = await reads.off_thread(request, results.download, store, run_id, timeout)
    return StreamingResponse(reads.chunks(request, stream(path, lay, timeout)), media_type="application/x-netcdf",
                             headers={"Content-Length": str(lay.size),
                                      "Content-Disposition": f'attachment; filename="{run_id}.nc"'})


@router.get("/runs/{run_id}/frames/{k}", response_model=Frame, responses=_FILE_ERRORS)
async def get_frame(run_id: RunId, store: StoreDep, request: Request,
                    k: Annotated[int, Path(ge=-10**6, le=10**6,
                                           description="Frame index; negative counts from the end.")],
                    variables: Annotated[str | None, Query(max_length=500, description="Comma-separated variables "
                                                           "(e.g. x,y,vx,viscosity); default all.")] = None):
    """One frame's per-particle variables as JSON."""
    chosen = [v.strip() for v in variables.split(",") if v.strip()] if variables else None
    return await reads.off_thread(request, results.frame, store, run_id, k, chosen,
                                  request.app.state.settings.read_timeout_s)


@router.get("/runs/{run_id}/diagnostics", response_model=Diagnostics, responses=_FILE_ERRORS)
async def get_diagnostics(run_id: RunId, store: StoreDep, request: Request,
                          since: Annotated[int, Query(ge=0, le=10**7, description="First frame to send (the "
                                                      "frames before it the caller has).")] = 0):
    """Per-frame series: energy, largest speed, time steps and their limits, solver iterations."""
    return await reads.off_thread(request, results.diagnostics, store, run_id,
                                  request.app.state.settings.read_timeout_s, since)


@router.get("/runs/{run_id}/preview.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}, **_FILE_ERRORS})
async def preview(run_id: RunId, store: StoreDep, request: Request,
                  field: Annotated[Literal[results.PREVIEW_FIELDS], Query(description="Colour by this field.")] = "speed",
                  k: Annotated[int, Query(ge=-10**6, le=10**6, description="Frame index; default the last.")] = -1):
    """A picture of one frame (default the last) coloured by a field."""
    png = await reads.off_thread(request, results.preview_png, store, run_id, field, k,
                                 request.app.state.settings.read_timeout_s)
    return Response(png, media_type="image/png")
