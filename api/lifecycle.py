"""What runs beside the endpoints: local workers or the Dask dispatcher, and the supervisor thread.

On start, runs left 'running' by a previous service whose workers are gone fail with the
reason; while the service runs, the supervisor fails runs of dead or silent workers and
restarts worker processes that exited; on stop, workers put their runs back in the queue.
"""

import logging
import threading
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI

from api.settings import Settings
from api.store import RunStore


def _supervise(settings: Settings, store: RunStore, state: dict[str, Any], stop: threading.Event) -> None:
    """Fail runs of dead workers and restart worker processes that exited."""
    from api.worker import spawn_workers

    while not stop.wait(2.0):
        try:
            store.reap(stale_after_s=settings.stale_after_s)
            for i, p in enumerate(state["workers"]):
                if p.poll() is not None and not stop.is_set():
                    state["workers"][i] = spawn_workers(settings, 1, share=len(state["workers"]))[0]
        except Exception:  # noqa: BLE001 - a locked database must not end supervision
            logging.getLogger("sphflow.api").exception("supervisor pass failed; retrying")


def lifespan(settings: Settings, store: RunStore, *, start_workers: bool):
    """The app's lifespan: the backend and the supervisor from start-up to shut-down."""

    @asynccontextmanager
    async def run(app: FastAPI):
        state: dict[str, Any] = {"workers": [], "dispatcher": None}
        stop = threading.Event()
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
        supervisor = threading.Thread(target=_supervise, args=(settings, store, state, stop), name="supervisor",
                                      daemon=True)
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

    return run
