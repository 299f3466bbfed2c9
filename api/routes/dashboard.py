"""The dashboard: HTML pages over the run store, for people (``/dashboard/``).

    /dashboard/                 the runs, newest first, with status and live progress
    /dashboard/runs/{id}        one run: progress, preview, diagnostics plot, downloads, spec
    /dashboard/sweeps/{id}      one sweep: its grid points, their runs and progress, the summary
    /dashboard/submit           a form for a built-in scene with overrides

Pages are Jinja2 templates (``api/templates``) rendered from the same records as the JSON
endpoints; a little JavaScript (``api/static/dashboard.js``) refreshes the live part of a
page from ``?partial=1`` while something is going, and posts the form to ``POST /runs``,
showing a 422's messages next to the fields they name. Nothing here is in the OpenAPI
document: the JSON API stays the interface for programs.
"""

from __future__ import annotations

import datetime
import inspect
import json
import math
import typing
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.templating import Jinja2Templates

from api import reads, results
from api.deps import RunId, SettingsDep, StoreDep, SweepId, record_or_404, sweep_or_404
from api.models import Run
from sphflow import run_status
from sphflow import scenes as scene_module

HERE = Path(__file__).resolve().parent.parent
templates = Jinja2Templates(directory=HERE / "templates")
#: the dashboard's own files, served by name from api/static (nothing else is reachable there)
STATIC = {"dashboard.js": "text/javascript", "dashboard.css": "text/css"}

router = APIRouter(include_in_schema=False)

#: the keywords every scene takes besides its own (sphflow.scenes._scenario)
COMMON_KEYWORDS = ("name", "t_end", "output_interval")
#: how often the browser refreshes a live part [ms]: while runs go, and while nothing does
POLL_ACTIVE_MS, POLL_IDLE_MS = 1000, 5000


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


def _page(request: Request, name: str, partial: bool, **context) -> HTMLResponse:
    """The whole page, or with ``partial`` only its live part (the template's ``live.html`` twin)."""
    context.setdefault("poll_ms", POLL_ACTIVE_MS)
    if partial:
        name = name.replace(".html", "_live.html")
    return templates.TemplateResponse(request, name, context, headers={"Cache-Control": "no-store"})


Partial = Annotated[bool, Query(description="Only the live part of the page.")]
ColourBy = Annotated[typing.Literal[results.PREVIEW_FIELDS],  # type: ignore[valid-type]
                     Query(description="Colour the preview by this field.")]


@router.get("/dashboard/static/{name}", response_class=FileResponse)
def static_file(name: str):
    if name not in STATIC:
        raise HTTPException(404, f"no file {name}")
    return FileResponse(HERE / "static" / name, media_type=STATIC[name], headers={"Cache-Control": "no-cache"})


@router.get("/", response_class=RedirectResponse)
def root():
    return RedirectResponse("/dashboard/")


@router.get("/dashboard", response_class=RedirectResponse)
def dashboard_slash():
    return RedirectResponse("/dashboard/")


@router.get("/dashboard/", response_class=HTMLResponse)
def runs_page(request: Request, store: StoreDep, settings: SettingsDep, partial: Partial = False,
              status: Annotated[typing.Literal[run_status.ALL] | None, Query()] = None,  # type: ignore[valid-type]
              limit: Annotated[int, Query(ge=1, le=500)] = 50,
              offset: Annotated[int, Query(ge=0, le=10**9)] = 0):
    from api.routes.service import warm_state

    rows, total = store.list(status, limit, offset)
    runs = [Run.from_record(r) for r in rows]
    warm, warmup, workers = warm_state(settings, store)
    active = not warm or any(r.status in (run_status.QUEUED, run_status.RUNNING) for r in runs)
    sweeps = list(dict.fromkeys(r.sweep_id for r in runs if r.sweep_id))
    return _page(request, "runs.html", partial, runs=runs, total=total, limit=limit, offset=offset,
                 status=status, statuses=run_status.ALL, sweeps=sweeps, warmup=warmup, workers=workers,
                 poll_ms=POLL_ACTIVE_MS if active else POLL_IDLE_MS)


@router.get("/dashboard/runs/{run_id}", response_class=HTMLResponse)
def run_page(request: Request, run_id: RunId, store: StoreDep, partial: Partial = False,
             field: ColourBy = "speed"):
    record_or_404(store, run_id)
    results.recheck(store, run_id, request.app.state.settings.read_timeout_s)
    run = Run.from_record(record_or_404(store, run_id), with_spec=True)
    has_file = store.trajectory(run_id).exists()
    return _page(request, "run.html", partial, run=run, has_file=has_file, field=field,
                 fields=results.PREVIEW_FIELDS, live=run.status not in run_status.FINAL,
                 spec_json=json.dumps(run.spec, indent=2))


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


def _kind(annotation: Any) -> tuple[str, list]:
    """How a scene keyword is entered: number, integer, bool, string, choice (with options) or json."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _kind(args[0])
    if origin is typing.Literal:
        return "choice", list(args)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)) and len(args) == 1:
        return _kind(args[0])
    if annotation is bool:
        return "bool", [True, False]
    if annotation is int:
        return "integer", []
    if annotation is float:
        return "number", []
    if annotation is str:
        return "string", []
    return "json", []


def scene_fields(name: str) -> list[dict]:
    """The form fields of a scene: its keywords, then the common ones it does not name itself."""
    fn = scene_module.SCENES[name]
    raw = inspect.unwrap(fn)
    hints = typing.get_type_hints(raw, include_extras=True)
    fields = []
    for p in inspect.signature(raw).parameters.values():
        if p.kind is inspect.Parameter.VAR_KEYWORD:
            continue
        kind, options = _kind(hints.get(p.name, Any))
        fields.append({"key": p.name, "kind": kind, "options": [json.dumps(o) for o in options],
                       "default": _shown(p.default, kind)})
    for key in COMMON_KEYWORDS:
        if key not in {f["key"] for f in fields}:
            kind = "string" if key == "name" else "number"
            fields.append({"key": key, "kind": kind, "options": [], "default": _shown(name if key == "name" else None,
                                                                                     kind)})
    return fields


def _shown(default: Any, kind: str) -> str:
    """A keyword's default as the form shows it (greyed in the empty field)."""
    if default is None:
        return JSON_EXAMPLE if kind == "json" else "scene's choice"
    return default if isinstance(default, str) and kind == "string" else json.dumps(default)


JSON_EXAMPLE = 'scene\'s choice; JSON, e.g. {"model": "bingham", "tau0": 10, "plastic_viscosity": 0.1}'


@router.get("/dashboard/submit", response_class=HTMLResponse)
def submit_page(request: Request, settings: SettingsDep,
                scene: Annotated[str, Query(max_length=100)] = "hydrostatic"):
    if scene not in scene_module.SCENES:
        scene = "hydrostatic"
    doc = inspect.getdoc(scene_module.SCENES[scene]) or ""
    return _page(request, "submit.html", False, scene=scene, scenes=list(scene_module.SCENES),
                 description=doc.split("\n\n")[0].replace("\n", " "), fields=scene_fields(scene),
                 needs_token=settings.token is not None, max_wall_time_s=settings.max_wall_time_s)
