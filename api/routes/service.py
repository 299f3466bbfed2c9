"""Service endpoints: health, the built-in scenes, the spec's JSON schema."""

import json
import os

from fastapi import APIRouter

import sphflow
from api.deps import Reads, SettingsDep, StoreDep
from api.models import Health
from sphflow import run_status
from sphflow import scenes as scene_module
from sphflow.spec import Scenario

router = APIRouter(tags=["service"])


@router.get("/health", response_model=Health)
def health(settings: SettingsDep, store: StoreDep):
    """Liveness, the backend and the queue length."""
    return Health(status="ok", version=sphflow.__version__,
                  backend=settings.dask_scheduler or f"local ({settings.workers} workers)",
                  queued=store.count(run_status.QUEUED), running=store.count(run_status.RUNNING),
                  restarts=int(os.environ.get("SPHFLOW_API_RESTARTS", "0")))


@router.get("/scenes", dependencies=Reads)
def scenes() -> dict[str, dict]:
    """Built-in scenes: description, keyword parameters, default spec (numerics resolved: what a run uses)."""
    import inspect

    from sphflow.numerics import resolve

    out = {}
    for name, fn in scene_module.SCENES.items():
        doc = inspect.getdoc(fn) or ""
        out[name] = {"description": doc.split("\n\n")[0].replace("\n", " "),
                     "parameters": [p for p in inspect.signature(fn).parameters if p != "kw"],
                     "spec": json.loads(resolve(fn())[0].model_dump_json())}
    return out


@router.get("/schema", dependencies=Reads)
def schema() -> dict:
    """JSON schema of the Scenario spec (also in the OpenAPI document)."""
    return Scenario.model_json_schema()
