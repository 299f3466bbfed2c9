"""Service endpoints: health, the built-in scenes, the spec's JSON schema."""

import json
import os

from fastapi import APIRouter

import sphflow
from api.deps import Reads, SettingsDep, StoreDep
from api.models import Health, WorkerState
from api.store import READY, WARMING
from sphflow import run_status
from sphflow import scenes as scene_module
from sphflow.spec import Scenario

router = APIRouter(tags=["service"])


def warm_state(settings, store) -> tuple[bool, str, list[WorkerState]]:
    """(warm, in words, the workers) from the workers' own records (api.worker.warm): the service's
    status and the dashboard's line. Warming on a cold cache says the expected compile time."""
    rows = store.workers()
    workers = [WorkerState(state=r["state"], compiling_s=r["compile_s"] if r["state"] == WARMING else None,
                           since=r["since"]) for r in rows]
    warming = [w for w in workers if w.state == WARMING]
    expected = [w.compiling_s for w in warming if w.compiling_s is not None]
    if expected:  # 0: no figure recorded
        about = f", about {max(expected):.0f} s" if max(expected) > 0 else ""
        return False, f"warming up (compiling{about})", workers
    if warming:
        return False, "warming up (loading the compiled code)", workers
    local = 0 if settings.dask_scheduler else settings.workers
    if sum(w.state == READY for w in workers) < local:
        return False, "starting", workers
    return True, "", workers


@router.get("/health", response_model=Health)
def health(settings: SettingsDep, store: StoreDep):
    """Liveness, the backend, the queue length and whether the workers have warmed up."""
    warm, words, workers = warm_state(settings, store)
    return Health(status="ok", version=sphflow.__version__,
                  backend=settings.dask_scheduler or f"local ({settings.workers} workers)",
                  queued=store.count(run_status.QUEUED), running=store.count(run_status.RUNNING),
                  restarts=int(os.environ.get("SPHFLOW_API_RESTARTS", "0")),
                  warm=warm, warmup=words, workers=workers)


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
