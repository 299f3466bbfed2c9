"""The run service: FastAPI over the run store, with local workers or a Dask cluster behind it.

    app = create_app(Settings.from_env())      # uvicorn api.app:app, or `sphflow serve`

Simulations never run in a request handler: ``POST /runs`` validates, checks the limits,
stores the spec and queues it; worker processes (or the Dask dispatcher) take it from
there, and every read endpoint serves what is on disk, also while a run is going.

The pieces: :mod:`api.routes` (the endpoints), :mod:`api.admission` (limits and the
queue cap), :mod:`api.deps` (settings, store and the token check as dependencies),
:mod:`api.errors` (the error answers), :mod:`api.auth` (the token), :mod:`api.lifecycle`
(workers and supervision), :mod:`api.supervisor` (the process tree of `sphflow serve`).
"""

import os

from fastapi import FastAPI

import sphflow
from api import openapi
from api.auth import TokenGate
from api.body_limit import BodyLimit
from api.errors import install_handlers
from api.lifecycle import lifespan
from api.routes import dashboard, results, runs, service, signin, sweeps
from api.settings import Settings
from api.store import RunStore


def create_app(settings: Settings | None = None, *, start_workers: bool = True) -> FastAPI:
    settings = settings or Settings.from_env()
    store = RunStore(settings.runs_dir)
    app = FastAPI(
        title="sphflow run service",
        version=sphflow.__version__,
        description="Submit viscoplastic SPH simulations, follow their progress and fetch their results. "
                    "Runs are queued in SQLite and executed by worker processes or a Dask cluster.",
        lifespan=lifespan(settings, store, start_workers=start_workers),
    )
    app.state.settings = settings
    app.state.store = store
    install_handlers(app)
    app.add_middleware(BodyLimit, max_bytes=settings.max_request_bytes)  # inside the gate: 401 before 413
    app.add_middleware(TokenGate, settings=settings)  # the token before the body (api.auth)
    for group in (service, runs, results, sweeps, dashboard, signin):
        app.include_router(group.router)
    openapi.install(app, settings)
    return app


def __getattr__(name: str):
    # `uvicorn api.app:app` builds the app from the environment on first access; under the
    # supervisor of `sphflow serve` (api.supervisor) the backend runs there, not here
    if name == "app":
        return create_app(start_workers=os.environ.get("SPHFLOW_API_ONLY") != "1")
    raise AttributeError(name)
