"""The run service: FastAPI over the run store, with local workers or a Dask cluster behind it.

    app = create_app(Settings.from_env())      # uvicorn api.app:app, or `sphflow serve`

Simulations never run in a request handler: ``POST /runs`` validates, checks the limits,
stores the spec and queues it; worker processes (or the Dask dispatcher) take it from
there, and every read endpoint serves what is on disk, also while a run is going.
"""


import json
import math
import secrets
import threading
from contextlib import asynccontextmanager
from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

from fastapi import Body, Depends, FastAPI, HTTPException, Path, Query, Request, Response
from fastapi.responses import FileResponse, JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import ValidationError
from starlette.background import BackgroundTask

import sphflow
from api import results
from api.models import Diagnostics, Frame, Health, Run, RunList, RunRequest, SceneRequest, Sweep, SweepRequest
from api.settings import Settings
from api.store import RunStore
from sphflow import scenes as scene_module
from sphflow.overrides import OverrideError, from_scene
from sphflow.spec import Scenario
from sphflow.sweeps import combine, grid_points, point_scenario, summarise_run

RunId = Annotated[str, Path(pattern="^[0-9a-f]{32}$", description="Run id: 32 hexadecimal digits.")]
SweepId = Annotated[str, Path(pattern="^[0-9a-f]{32}$", description="Sweep id: 32 hexadecimal digits.")]


class LimitError(Exception):
    """A request within the schema but beyond a configured limit, or an invalid scene override."""

    def __init__(self, status: int, loc: list, msg: str, kind: str):
        self.status, self.loc, self.msg, self.kind = status, loc, msg, kind


def _validation_detail(err: ValidationError, prefix: list) -> list[dict]:
    return [{"loc": [*prefix, *e["loc"]], "msg": e["msg"], "type": e["type"]} for e in err.errors()]


# ------------------------------------------------------------------ admission

def count_particles(s: Scenario, cap: int) -> int:
    """Particles of a scenario; refuses without building when a bound already passes ``cap``."""
    from sphflow.derived import derive
    from sphflow.particles import build_particles

    bound = 0.0
    for block in [*s.fluid, *s.walls]:
        sites = 1.0
        for a in range(s.dim):
            sites *= (block.hi[a] - block.lo[a]) / s.dx + 2.0
        bound += sites
    if not math.isfinite(bound) or bound > 4 * cap:
        raise LimitError(422, ["body", "dx"], f"about {bound:.3g} particles; this service takes at most {cap:,}",
                         "limit.particles")
    return build_particles(s, derive(s)).n


def scenario_from_request(body: SceneRequest | Scenario, loc: list) -> tuple[Scenario, bool]:
    """The scenario of a request, and whether the request set ``max_steps`` itself.

    A budget equal to the spec's default counts as not set (the specs of GET /scenes
    carry it), so such a run gets the service's cap instead of a refusal."""
    default = type(body.numerics).model_fields["max_steps"].default if isinstance(body, Scenario) else None
    if isinstance(body, Scenario):
        return body, body.numerics.max_steps != default
    try:
        s = from_scene(body.scene, dict(body.overrides))
    except ValidationError as err:
        raise LimitError(422, [], "", "") from err
    except OverrideError as err:
        raise LimitError(422, [*loc, "overrides", err.key], err.reason, "value_error") from err
    except Exception as err:  # noqa: BLE001 - a scene refusing its arguments (e.g. an overflow) is a 422
        raise LimitError(422, [*loc, "overrides"], f"{type(err).__name__}: {str(err).strip(chr(39))}",
                         "value_error") from err
    asked = any(k in ("max_steps", "numerics.max_steps") for k in body.overrides)
    return s, asked


def admit(settings: Settings, body, loc: list) -> tuple[Scenario, int]:
    """Validate a run request against the service limits; returns the scenario and its particles."""
    try:
        s, asked_steps = scenario_from_request(body, loc)
    except LimitError as err:
        cause = err.__cause__
        if isinstance(cause, ValidationError):
            raise RequestInvalid(_validation_detail(cause, [*loc, "overrides"])) from cause
        raise
    if s.numerics.max_steps > settings.max_steps:
        if asked_steps:
            raise LimitError(422, [*loc, "numerics", "max_steps"],
                             f"{s.numerics.max_steps:,} steps asked; this service allows at most "
                             f"{settings.max_steps:,}",
                             "limit.steps")
        s = s.model_copy(update={"numerics": s.numerics.model_copy(update={"max_steps": settings.max_steps})})
    for k, block in enumerate(s.fluid):
        if block.mesh is not None:
            # a path would make the service read its own disk on a client's behalf
            raise LimitError(422, [*loc, "fluid", k, "mesh"], "surface mesh files are read from the local disk: "
                             "the service does not take them; run mesh scenes with the library or `sphflow run`",
                             "value_error")
    try:
        particles = count_particles(s, settings.max_particles)
    except LimitError as err:
        err.loc = [*loc, *err.loc[1:]]
        raise
    except Exception as err:  # noqa: BLE001 - any failure to lay out a user's spec is the spec's fault
        raise LimitError(422, loc, f"cannot build the particles: {type(err).__name__}: {err}", "value_error") from err
    if particles > settings.max_particles:
        raise LimitError(422, [*loc, "dx"], f"{particles:,} particles; this service takes at most "
                         f"{settings.max_particles:,}", "limit.particles")
    return s, particles


class RequestInvalid(Exception):
    def __init__(self, detail: list[dict]):
        self.detail = detail


# ------------------------------------------------------------------ the app

def create_app(settings: Settings | None = None, *, start_workers: bool = True) -> FastAPI:
    settings = settings or Settings.from_env()
    store = RunStore(settings.runs_dir)
    state: dict[str, Any] = {"workers": [], "dispatcher": None}
    stop = threading.Event()

    def supervise():
        """Fail runs of dead workers and restart worker processes that exited."""
        import logging

        from api.worker import spawn_workers

        while not stop.wait(2.0):
            try:
                store.reap(stale_after_s=settings.stale_after_s)
                for i, p in enumerate(state["workers"]):
                    if p.poll() is not None and not stop.is_set():
                        state["workers"][i] = spawn_workers(settings, 1, share=len(state["workers"]))[0]
            except Exception:  # noqa: BLE001 - a locked database must not end supervision
                logging.getLogger("sphflow.api").exception("supervisor pass failed; retrying")

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        # runs left 'running' by a previous service whose workers are gone fail, with the reason
        store.reap(stale_after_s=settings.stale_after_s, dead_kinds=("dask",))
        for stale in store.runs_dir.glob("*/.snapshot-*.nc"):  # downloads cut short by a stop
            stale.unlink(missing_ok=True)
        if start_workers:
            if settings.dask_scheduler:
                from api.dask_backend import DaskDispatcher

                state["dispatcher"] = DaskDispatcher(settings, store)
                state["dispatcher"].start()
            elif settings.workers:
                from api.worker import spawn_workers

                state["workers"] = spawn_workers(settings, settings.workers)
        supervisor = threading.Thread(target=supervise, name="supervisor", daemon=True)
        supervisor.start()
        try:
            yield
        finally:
            stop.set()
            supervisor.join()  # no respawn after this point
            if state["dispatcher"] is not None:
                state["dispatcher"].stop()
            from api.worker import stop_workers

            stop_workers(state["workers"], store=store)

    app = FastAPI(
        title="sphflow run service",
        version=sphflow.__version__,
        description="Submit viscoplastic SPH simulations, follow their progress and fetch their results. "
                    "Runs are queued in SQLite and executed by worker processes or a Dask cluster.",
        lifespan=lifespan,
        # Starlette counts the body as it streams in (chunked uploads too) and answers 413
        max_body_size=settings.max_request_bytes,
    )
    app.state.settings = settings
    app.state.store = store
    bearer = HTTPBearer(auto_error=False, description="Required on state-changing requests when a token is set.")

    def require_token(credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]):
        if settings.token is None:
            return
        if credentials is None or not secrets.compare_digest(credentials.credentials.encode(), settings.token.encode()):
            raise HTTPException(401, "a valid bearer token is required for this request",
                                headers={"WWW-Authenticate": "Bearer"})

    @app.exception_handler(LimitError)
    async def on_limit(request: Request, err: LimitError):
        return JSONResponse({"detail": [{"loc": err.loc, "msg": err.msg, "type": err.kind}]}, err.status)

    @app.exception_handler(RequestInvalid)
    async def on_invalid(request: Request, err: RequestInvalid):
        return JSONResponse({"detail": err.detail}, 422)

    def record_or_404(run_id: str) -> dict:
        record = store.get(run_id)
        if record is None:
            raise HTTPException(404, f"no run {run_id}")
        return record

    def trajectory_or_404(record: dict) -> FilePath:
        path = store.trajectory(record["id"])
        if not path.exists():
            raise HTTPException(404, f"run {record['id']} is {record['status']} and has no trajectory yet")
        return path

    def check_queue(extra: int):
        queued = store.count("queued")
        if queued + extra > settings.max_queued:
            raise HTTPException(429, f"{queued} runs are queued and the limit is {settings.max_queued}; "
                                "retry when some have started", headers={"Retry-After": "10"})

    # -------------------------------------------------------------- service

    @app.get("/health", response_model=Health, tags=["service"])
    def health():
        """Liveness, the backend and the queue length."""
        return Health(status="ok", version=sphflow.__version__,
                      backend=settings.dask_scheduler or f"local ({settings.workers} workers)",
                      queued=store.count("queued"), running=store.count("running"))

    @app.get("/scenes", tags=["service"])
    def scenes() -> dict[str, dict]:
        """Built-in scenes: description, keyword parameters and default spec."""
        import inspect

        out = {}
        for name, fn in scene_module.SCENES.items():
            doc = inspect.getdoc(fn) or ""
            out[name] = {"description": doc.split("\n\n")[0].replace("\n", " "),
                         "parameters": [p for p in inspect.signature(fn).parameters if p != "kw"],
                         "spec": json.loads(fn().model_dump_json())}
        return out

    @app.get("/schema", tags=["service"])
    def schema() -> dict:
        """JSON schema of the Scenario spec (also in the OpenAPI document)."""
        return Scenario.model_json_schema()

    # -------------------------------------------------------------- runs

    @app.post("/runs", status_code=202, response_model=Run, tags=["runs"], dependencies=[Depends(require_token)],
              responses={401: {"description": "token missing or wrong"}, 413: {"description": "body too large"},
                         429: {"description": "queue full"}})
    def submit(body: Annotated[RunRequest, Body(description="A full Scenario, or {scene, overrides}.")],
               response: Response,
               max_wall_time_s: Annotated[float | None, Query(gt=0, description="Wall-time cap of this run [s]; "
                                                              "at most the service's cap.")] = None):
        """Validate, store and queue a run; 202 with the run and its Location."""
        if max_wall_time_s is not None and max_wall_time_s > settings.max_wall_time_s:
            raise LimitError(422, ["query", "max_wall_time_s"],
                             f"{max_wall_time_s:g} s asked; this service allows at most {settings.max_wall_time_s:g} s",
                             "limit.wall_time")
        s, particles = admit(settings, body, ["body"])
        check_queue(1)
        record = store.create(s.model_dump_json(), name=s.name, particles=particles, t_end=s.t_end,
                              max_wall_time_s=max_wall_time_s or settings.max_wall_time_s)
        response.headers["Location"] = f"/runs/{record['id']}"
        return Run.from_record(record)

    @app.get("/runs", response_model=RunList, tags=["runs"])
    def list_runs(status: Annotated[Literal["queued", "running", "succeeded", "failed", "cancelled"] | None,
                                    Query(description="Only runs with this status.")] = None,
                  limit: Annotated[int, Query(ge=1, le=500, description="Page size.")] = 50,
                  offset: Annotated[int, Query(ge=0, le=10**9, description="Runs to skip.")] = 0):
        """Runs, newest first, optionally filtered by status, paginated."""
        rows, total = store.list(status, limit, offset)
        return RunList(runs=[Run.from_record(r) for r in rows], total=total, limit=limit, offset=offset)

    @app.get("/runs/{run_id}", response_model=Run, tags=["runs"], responses={404: {"description": "no such run"}})
    def get_run(run_id: RunId):
        """Status, progress, failure reason, timestamps and the spec."""
        return Run.from_record(record_or_404(run_id), with_spec=True)

    def cancel(run_id: str):
        record = record_or_404(run_id)
        if record["status"] in ("succeeded", "failed", "cancelled"):
            raise HTTPException(409, f"run {run_id} has already ended: {record['status']}")
        if store.cancel(run_id) in ("succeeded", "failed"):
            raise HTTPException(409, f"run {run_id} ended before the cancel arrived")
        return Run.from_record(store.get(run_id))

    @app.post("/runs/{run_id}/cancel", status_code=202, response_model=Run, tags=["runs"],
              dependencies=[Depends(require_token)],
              responses={404: {"description": "no such run"}, 409: {"description": "already ended"}})
    def cancel_post(run_id: RunId):
        """Cancel: a queued run never starts; a running run stops within seconds and keeps its frames."""
        return cancel(run_id)

    @app.delete("/runs/{run_id}", status_code=202, response_model=Run, tags=["runs"],
                dependencies=[Depends(require_token)],
                responses={404: {"description": "no such run"}, 409: {"description": "already ended"}})
    def cancel_delete(run_id: RunId):
        """The same as POST /runs/{id}/cancel (the record and files are kept)."""
        return cancel(run_id)

    @app.get("/runs/{run_id}/trajectory.nc", tags=["results"], response_class=FileResponse,
             responses={200: {"content": {"application/x-netcdf": {}}}, 404: {"description": "no file yet"}})
    def trajectory(run_id: RunId):
        """The NetCDF trajectory; while the run goes, a valid file of the frames so far."""
        record = record_or_404(run_id)
        path = trajectory_or_404(record)
        copy = results.snapshot(path)
        return FileResponse(copy, media_type="application/x-netcdf", filename=f"{run_id}.nc",
                            background=BackgroundTask(copy.unlink, missing_ok=True))

    @app.get("/runs/{run_id}/frames/{k}", response_model=Frame, tags=["results"],
             responses={404: {"description": "no such run or frame"}})
    def get_frame(run_id: RunId,
                  k: Annotated[int, Path(ge=-10**6, le=10**6,
                                         description="Frame index; negative counts from the end.")],
                  variables: Annotated[str | None, Query(max_length=500, description="Comma-separated variables "
                                                         "(e.g. x,y,vx,viscosity); default all.")] = None):
        """One frame's per-particle variables as JSON."""
        path = trajectory_or_404(record_or_404(run_id))
        chosen = [v.strip() for v in variables.split(",") if v.strip()] if variables else None
        try:
            return results.frame(path, k, chosen)
        except IndexError as err:
            raise HTTPException(404, str(err)) from err
        except KeyError as err:
            raise LimitError(422, ["query", "variables"], str(err).strip("'\""), "value_error") from err

    @app.get("/runs/{run_id}/diagnostics", response_model=Diagnostics, tags=["results"],
             responses={404: {"description": "no such run or no file yet"}})
    def get_diagnostics(run_id: RunId):
        """Time series per frame: kinetic energy, largest speed, time step and the limit that set it."""
        return results.diagnostics(trajectory_or_404(record_or_404(run_id)))

    @app.get("/runs/{run_id}/preview.png", tags=["results"], response_class=Response,
             responses={200: {"content": {"image/png": {}}}, 404: {"description": "no such run or frame"}})
    def preview(run_id: RunId,
                field: Annotated[Literal[results.PREVIEW_FIELDS], Query(description="Colour by this field.")] = "speed",
                k: Annotated[int, Query(ge=-10**6, le=10**6, description="Frame index; default the last.")] = -1):
        """A picture of one frame (default the last) coloured by a field."""
        path = trajectory_or_404(record_or_404(run_id))
        try:
            png = results.preview_png(path, field, k)
        except IndexError as err:
            raise HTTPException(404, str(err)) from err
        except ValueError as err:
            raise LimitError(422, ["query", "field"], str(err).strip("'\""), "value_error") from err
        return Response(png, media_type="image/png")

    # -------------------------------------------------------------- sweeps

    @app.post("/sweeps", status_code=202, response_model=Sweep, tags=["sweeps"], dependencies=[Depends(require_token)],
              responses={401: {"description": "token missing or wrong"}, 429: {"description": "queue full"}})
    def submit_sweep(body: SweepRequest, response: Response):
        """One run per grid point of a base scenario; the combined summary at /sweeps/{id}/summary.nc."""
        count = math.prod(len(v) for v in body.grid.values())  # before building any point
        if count > settings.max_sweep_points:
            raise LimitError(422, ["body", "grid"], f"{count:,} points; this service takes at most "
                             f"{settings.max_sweep_points}", "limit.sweep_points")
        try:
            points = grid_points(body.grid)
        except ValueError as err:
            raise LimitError(422, ["body", "grid"], str(err), "value_error") from err
        check_queue(len(points))
        admitted = []
        for index, point in enumerate(points):
            base = body.base
            if isinstance(base, SceneRequest):
                # built without re-validation: the merged overrides may outnumber a request's own
                req = SceneRequest.model_construct(scene=base.scene, overrides={**base.overrides, **point})
            else:
                try:
                    req = point_scenario(base, point)
                except ValidationError as err:
                    raise RequestInvalid(_validation_detail(err, ["body", "grid", f"point {index}"])) from err
                except (KeyError, IndexError, ValueError, TypeError) as err:
                    raise LimitError(422, ["body", "grid"], f"point {index}: {err}", "value_error") from err
            admitted.append(admit(settings, req, ["body", "grid", f"point {index}"]))
        base_json = json.loads(body.base.model_dump_json())
        sweep_id = store.create_sweep(base_json, body.grid, len(points))
        for index, (s, particles) in enumerate(admitted):
            store.create(s.model_dump_json(), name=s.name, particles=particles, t_end=s.t_end,
                         max_wall_time_s=settings.max_wall_time_s, sweep_id=sweep_id, sweep_index=index)
        response.headers["Location"] = f"/sweeps/{sweep_id}"
        return sweep_view(store.get_sweep(sweep_id))

    def sweep_view(sw: dict) -> Sweep:
        counts: dict[str, int] = {}
        for r in sw["runs"]:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        return Sweep(id=sw["id"], points=sw["points"], grid=sw["grid"], status_counts=counts,
                     runs=[r["id"] for r in sw["runs"]], summary=f"/sweeps/{sw['id']}/summary.nc")

    def sweep_or_404(sweep_id: str) -> dict:
        sw = store.get_sweep(sweep_id)
        if sw is None:
            raise HTTPException(404, f"no sweep {sweep_id}")
        return sw

    @app.get("/sweeps/{sweep_id}", response_model=Sweep, tags=["sweeps"], responses={404: {"description": "no sweep"}})
    def get_sweep(sweep_id: SweepId):
        """The sweep's runs and how many are in each status."""
        return sweep_view(sweep_or_404(sweep_id))

    @app.get("/sweeps/{sweep_id}/summary.nc", tags=["sweeps"], response_class=Response,
             responses={200: {"content": {"application/x-netcdf": {}}}, 404: {"description": "no sweep"}})
    def sweep_summary(sweep_id: SweepId):
        """The combined summary (xarray Dataset as NetCDF), swept parameters as dimensions; NaN where not run yet."""
        sw = sweep_or_404(sweep_id)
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

    return app


def __getattr__(name: str):
    # `uvicorn api.app:app` builds the app from the environment on first access
    if name == "app":
        return create_app()
    raise AttributeError(name)
