"""Run endpoints: submit, list, read and cancel runs."""

from typing import Annotated, Literal

from fastapi import APIRouter, Body, HTTPException, Query, Request, Response

from api.admission import submit_run
from api.results import recheck
from api.deps import Reads, RunId, SettingsDep, StoreDep, Writes, record_or_404, trusted
from api.models import Run, RunList, RunRequest
from api.store import RunStore
from sphflow import run_status

router = APIRouter(tags=["runs"])


@router.post("/runs", status_code=202, response_model=Run, dependencies=Writes,
             responses={401: {"description": "token missing or wrong"}, 413: {"description": "body too large"},
                        429: {"description": "queue full"}})
def submit(body: Annotated[RunRequest, Body(description="A full Scenario, or {scene, overrides}.")],
           response: Response, settings: SettingsDep, store: StoreDep,
           max_wall_time_s: Annotated[float | None, Query(gt=0, description="Wall-time cap of this run [s]; "
                                                          "at most the service's cap.")] = None):
    """Validate, store and queue a run; 202 with the run and its Location."""
    record = submit_run(settings, store, body, max_wall_time_s)
    response.headers["Location"] = f"/runs/{record['id']}"
    return Run.from_record(record)


@router.get("/runs", response_model=RunList, dependencies=Reads)
def list_runs(store: StoreDep, request: Request,
              status: Annotated[Literal[run_status.ALL] | None,  # type: ignore[valid-type]
                                Query(description="Only runs with this status.")] = None,
              limit: Annotated[int, Query(ge=1, le=500, description="Page size.")] = 50,
              offset: Annotated[int, Query(ge=0, le=10**9, description="Runs to skip.")] = 0):
    """Runs, newest first, optionally filtered by status, paginated."""
    rows, total = store.list(status, limit, offset)
    show = trusted(request)
    return RunList(runs=[Run.from_record(r, show_worker=show) for r in rows], total=total, limit=limit, offset=offset)


@router.get("/runs/{run_id}", response_model=Run, dependencies=Reads, responses={404: {"description": "no such run"}})
def get_run(run_id: RunId, store: StoreDep, settings: SettingsDep, request: Request):
    """Status, progress, failure reason, timestamps, the spec, and what is wrong with its file, if anything."""
    record_or_404(store, run_id)
    recheck(store, run_id, settings.read_timeout_s)  # file_problem follows the file
    return Run.from_record(record_or_404(store, run_id), with_spec=True, show_worker=trusted(request))


def cancel(store: RunStore, run_id: str) -> Run:
    record = record_or_404(store, run_id)
    if record["status"] in run_status.FINAL:
        raise HTTPException(409, f"run {run_id} has already ended: {record['status']}")
    if store.cancel(run_id) in (run_status.SUCCEEDED, run_status.FAILED):
        raise HTTPException(409, f"run {run_id} ended before the cancel arrived")
    return Run.from_record(store.get(run_id))


_CANCEL_RESPONSES = {404: {"description": "no such run"}, 409: {"description": "already ended"}}


@router.post("/runs/{run_id}/cancel", status_code=202, response_model=Run, dependencies=Writes,
             responses=_CANCEL_RESPONSES, summary="Cancel a run")
def cancel_post(run_id: RunId, store: StoreDep):
    """Cancel: a queued run never starts; a running run stops within seconds and keeps its frames."""
    return cancel(store, run_id)


@router.delete("/runs/{run_id}", status_code=202, response_model=Run, dependencies=Writes,
               responses=_CANCEL_RESPONSES, summary="Cancel a run (as POST /runs/{id}/cancel)")
def cancel_delete(run_id: RunId, store: StoreDep):
    """Cancels the run, as POST /runs/{id}/cancel does; it does not delete its record or its files."""
    return cancel(store, run_id)
