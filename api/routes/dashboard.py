"""The dashboard: HTML pages over the run store, for people (``/dashboard/``).

    /dashboard/                 the runs: filters, the settings that differ as columns, live progress
    /dashboard/runs/{id}        one run: progress, the frame view with its scrubber, the diagnostics plots
    /dashboard/compare?ids=..   two or more runs side by side: diagnostics on one plot, the spec difference
    /dashboard/sweeps/{id}      one sweep: a summary metric over the swept parameters, its points
    /dashboard/submit           a form for a built-in scene (one run, or a sweep over a grid)

Pages are Jinja2 templates (``api/templates``) rendered from the same records as the JSON
endpoints; the scripts in ``api/static`` refresh the live part of a page from ``?partial=1``,
draw the plots and frames in the browser from the JSON API (uPlot and regl, vendored in
``api/static/vendor``), and post the form. Nothing here is in the OpenAPI document.
"""

from __future__ import annotations

import datetime
import inspect
import json
import math
import typing
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.templating import Jinja2Templates

from api import reads, results, settings_table
from api.auth import COOKIE, cookie_token
from api.deps import RunId, SettingsDep, StoreDep, SweepId, record_or_404, sweep_or_404
from api.form_fields import scene_fields  # noqa: F401 - the form's fields (tests import them from here)
from api.models import Run
from sphflow import run_status
from sphflow import scenes as scene_module

HERE = Path(__file__).resolve().parent.parent
templates = Jinja2Templates(directory=HERE / "templates")
#: the dashboard's own files and the vendored libraries, served by name (nothing else is reachable there)
STATIC = {"dashboard.js": "text/javascript", "dashboard.css": "text/css", "plots.js": "text/javascript",
          "frames.js": "text/javascript", "run.js": "text/javascript",
          "vendor/uPlot.iife.min.js": "text/javascript", "vendor/uPlot.min.css": "text/css",
          "vendor/regl.min.js": "text/javascript"}

router = APIRouter(include_in_schema=False)

#: how often the browser refreshes a live part [ms]: while runs go, and while nothing does
POLL_ACTIVE_MS, POLL_IDLE_MS = 1000, 5000
#: settings shown as columns of the runs list (the comparison shows them all)
SETTING_COLUMNS = 6
MAX_COMPARED = 10


def _clock(epoch: float | None) -> str:
    if epoch is None:
        return "–"
    return datetime.datetime.fromtimestamp(epoch, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def _duration(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "–"
    s = int(round(seconds))
    h, rest = divmod(s, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


templates.env.filters["clock"] = _clock
templates.env.filters["duration"] = _duration


def _signed_in(request: Request) -> bool:
    return cookie_token(request.headers.get("cookie")) is not None


def _page(request: Request, name: str, partial: bool, status_code: int = 200, **context) -> HTMLResponse:
    """The whole page, or with ``partial`` only its live part (the template's ``live.html`` twin)."""
    context.setdefault("poll_ms", POLL_ACTIVE_MS)
    context.setdefault("has_token", request.app.state.settings.token is not None)
    context.setdefault("signed_in", _signed_in(request))
    if partial:
        name = name.replace(".html", "_live.html")
    return templates.TemplateResponse(request, name, context, status_code=status_code,
                                      headers={"Cache-Control": "no-store"})


def error_page(request: Request, status: int, message: str, headers: dict | None = None) -> HTMLResponse:
    """An error of a dashboard page, as a page (api.errors sends dashboard paths here)."""
    response = _page(request, "error.html", False, status_code=status, status=status, message=message)
    for k, v in (headers or {}).items():
        response.headers[k] = v
    return response


def wants_page(request: Request) -> bool:
    """Whether an error answers a dashboard page (HTML), not one of its pictures or files."""
    path = request.url.path
    return path.startswith("/dashboard") and not path.startswith("/dashboard/static/") \
        and not path.endswith(".png") and request.query_params.get("partial") is None


Partial = Annotated[bool, Query(description="Only the live part of the page.")]
ColourBy = Annotated[typing.Literal[results.PREVIEW_FIELDS],  # type: ignore[valid-type]
                     Query(description="Colour the preview by this field.")]


@router.get("/dashboard/static/{name:path}", response_class=FileResponse)
def static_file(name: str):
    if name not in STATIC:
        raise HTTPException(404, f"no file {name}")
    cache = "public, max-age=86400" if name.startswith("vendor/") else "no-cache"  # vendored: pinned versions
    return FileResponse(HERE / "static" / name, media_type=STATIC[name], headers={"Cache-Control": cache})


@router.get("/", response_class=RedirectResponse)
def root():
    return RedirectResponse("/dashboard/")


@router.get("/dashboard", response_class=RedirectResponse)
def dashboard_slash():
    return RedirectResponse("/dashboard/")


@router.get("/dashboard/", response_class=HTMLResponse)
def runs_page(request: Request, store: StoreDep, settings: SettingsDep, partial: Partial = False,
              status: Annotated[typing.Literal[run_status.ALL] | None, Query()] = None,  # type: ignore[valid-type]
              scene: Annotated[str | None, Query(max_length=200)] = None,
              q: Annotated[str | None, Query(max_length=200)] = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 50,
              offset: Annotated[int, Query(ge=0, le=10**9)] = 0):
    from api.routes.service import warm_state

    rows, total = store.list(status or None, limit, offset, name=scene or None, text=(q or "").strip() or None)
    runs = [Run.from_record(r) for r in rows]
    columns, flat, more = settings_table.table([r["spec"] for r in rows], SETTING_COLUMNS)
    warm, warmup, workers = warm_state(settings, store)
    active = not warm or any(r.status in (run_status.QUEUED, run_status.RUNNING) for r in runs)
    sweeps = list(dict.fromkeys(r.sweep_id for r in runs if r.sweep_id))
    query = {k: v for k, v in (("status", status), ("scene", scene), ("q", q)) if v}
    return _page(request, "runs.html", partial, runs=runs, total=total, limit=limit, offset=offset,
                 status=status, scene=scene or "", q=q or "", statuses=run_status.ALL, names=store.names(),
                 columns=columns, settings=flat, more_columns=more, sweeps=sweeps, warmup=warmup, workers=workers,
                 query=query, poll_ms=(POLL_ACTIVE_MS if len(runs) <= 200 else POLL_IDLE_MS) if active
                 else POLL_IDLE_MS)


@router.get("/dashboard/runs/{run_id}", response_class=HTMLResponse)
def run_page(request: Request, run_id: RunId, store: StoreDep, partial: Partial = False):
    record_or_404(store, run_id)
    results.recheck(store, run_id, request.app.state.settings.read_timeout_s)
    run = Run.from_record(record_or_404(store, run_id), with_spec=True)
    has_file = store.trajectory(run_id).exists()
    return _page(request, "run.html", partial, run=run, has_file=has_file, dim=int(run.spec.get("dim", 2)),
                 live=run.status not in run_status.FINAL, spec_json=json.dumps(run.spec, indent=2))


@router.get("/dashboard/compare", response_class=HTMLResponse)
def compare_page(request: Request, store: StoreDep,
                 ids: Annotated[list[str], Query(max_length=MAX_COMPARED)] = []):  # noqa: B006 - FastAPI's way
    wanted = list(dict.fromkeys(i for part in ids for i in part.split(",") if i))
    records = store.get_many(wanted)
    unknown = [i for i in wanted if i not in {r["id"] for r in records}]
    if unknown:
        raise HTTPException(404, f"no run {', '.join(unknown)}")
    if len(records) < 2:
        raise HTTPException(422, "choose two or more runs to compare (the boxes in the runs list)")
    runs = [Run.from_record(r) for r in records]
    keys, flat, _ = settings_table.table([r["spec"] for r in records])
    return _page(request, "compare.html", False, runs=runs, keys=keys, settings=flat)


def _diagnostics_png(store, run_id: str, timeout: float) -> bytes:
    """The diagnostics plot from the per-frame scalars only (no per-particle variable is
    read), read under the service's NetCDF lock with its timeout and file-problem answers
    (:mod:`api.results`), drawn outside it."""
    from sphflow.render import diagnostics_png
    from sphflow.trajectory import read_run

    _, path = results.run_file(store, run_id)
    with results.reading(store, run_id, path), read_run(path, timeout) as ds:
        scalars = ds[[v for v in ds.data_vars if "particle" not in ds[v].dims]].load()
    if scalars.sizes.get("time", 0) == 0:
        raise HTTPException(404, f"run {run_id} has no frames yet")
    return diagnostics_png(scalars)


def _png(data: bytes) -> Response:
    return Response(data, media_type="image/png", headers={"Cache-Control": "no-cache"})


@router.get("/dashboard/runs/{run_id}/preview.png", response_class=Response)
async def preview_picture(run_id: RunId, store: StoreDep, request: Request,
                          field: ColourBy = "speed",
                          k: Annotated[int, Query(ge=-10**6, le=10**6)] = -1):
    """The picture of ``GET /runs/{id}/preview.png`` (the same read, off the event loop)."""
    return _png(await reads.off_thread(request, results.preview_png, store, run_id, field, k,
                                       request.app.state.settings.read_timeout_s))


@router.get("/dashboard/runs/{run_id}/diagnostics.png", response_class=Response)
async def diagnostics_picture(run_id: RunId, store: StoreDep, request: Request):
    """The run's diagnostics plot (``sphflow render``'s), from the per-frame scalars only."""
    return _png(await reads.off_thread(request, _diagnostics_png, store, run_id,
                                       request.app.state.settings.read_timeout_s))


@router.get("/dashboard/sweeps/{sweep_id}", response_class=HTMLResponse)
def sweep_page(request: Request, sweep_id: SweepId, store: StoreDep, partial: Partial = False):
    from sphflow.sweeps import grid_points

    sw = sweep_or_404(store, sweep_id)
    runs = [Run.from_record(r) for r in sw["runs"]]
    points = grid_points(sw["grid"])
    counts: dict[str, int] = {}
    for r in runs:
        counts[r.status] = counts.get(r.status, 0) + 1
    return _page(request, "sweep.html", partial, sweep=sw, rows=list(zip(points, runs)), counts=counts,
                 keys=list(sw["grid"]), live=any(r.status not in run_status.FINAL for r in runs),
                 base_json=json.dumps(sw["base"], indent=2))


@router.get("/dashboard/submit", response_class=HTMLResponse)
def submit_page(request: Request, settings: SettingsDep,
                scene: Annotated[str, Query(max_length=100)] = "hydrostatic"):
    if scene not in scene_module.SCENES:
        scene = "hydrostatic"
    doc = inspect.getdoc(scene_module.SCENES[scene]) or ""
    return _page(request, "submit.html", False, scene=scene, scenes=list(scene_module.SCENES),
                 description=doc.split("\n\n")[0].replace("\n", " "), fields=scene_fields(scene),
                 needs_token=settings.token is not None and not _signed_in(request),
                 max_wall_time_s=settings.max_wall_time_s, max_sweep_points=settings.max_sweep_points)


__all__ = ["router", "templates", "error_page", "wants_page", "COOKIE", "scene_fields"]
