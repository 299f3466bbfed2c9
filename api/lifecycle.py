"""What runs beside the endpoints: local workers or the Dask dispatcher, and the supervisor thread.

On start, runs left 'running' by a previous service whose workers are gone fail with the
reason; while the service runs, the supervisor fails runs of dead or silent workers and
restarts worker processes that exited; on stop, workers put their runs back in the queue.
A failed run's file says so too (its ``status`` attribute), as its writer is gone.

:class:`Backend` is all of that; the app's lifespan holds one when the app starts its
own workers, and the supervisor process of `sphflow serve` holds it otherwise
(:mod:`api.supervisor`), so that the API process can be restarted without its runs.
"""

from __future__ import annotations

import logging
import threading
from contextlib import asynccontextmanager

from fastapi import FastAPI

from api.settings import Settings
from api.store import RunStore

log = logging.getLogger("sphflow.api")


def reap(settings: Settings, store: RunStore, **kw) -> list[str]:
    """Fail the runs of dead or silent workers (``RunStore.reap``) and mark their files failed."""
    from api.worker import settle

    failed = store.reap(stale_after_s=settings.stale_after_s, **kw)
    for run_id in failed:
        try:  # the file's status, reason and frame count those of the record
            settle(store, run_id, timeout=settings.read_timeout_s)
        except Exception:  # noqa: BLE001 - the record has the outcome; a broken or locked file keeps its own
            log.exception("could not mark the file of reaped run %s failed", run_id)
    return failed


class Backend:
    """Local worker processes or the Dask dispatcher, with the supervisor thread over them."""

    def __init__(self, settings: Settings, store: RunStore):
        self.settings, self.store = settings, store
        self.workers: list = []
        self.dispatcher = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._supervise, name="supervisor", daemon=True)

    def start(self) -> Backend:
        # runs left 'running' by a previous service whose workers are gone fail, with the reason
        reap(self.settings, self.store, dead_kinds=("dask",))
        for stale in self.store.runs_dir.glob("*/.snapshot-*.nc"):  # copies made by downloads of older versions
            stale.unlink(missing_ok=True)
        if self.settings.dask_scheduler:
            from api.dask_backend import DaskDispatcher

            self.dispatcher = DaskDispatcher(self.settings, self.store)
            self.dispatcher.start()
        elif self.settings.workers:
            from api.worker import spawn_workers

            self.workers = spawn_workers(self.settings, self.settings.workers)
        self._thread.start()
        return self

    def _supervise(self) -> None:
        """Fail runs of dead workers and restart worker processes that exited."""
        from api.worker import spawn_workers

        while not self._stop.wait(2.0):
            try:
                reap(self.settings, self.store)
                for i, p in enumerate(self.workers):
                    if p.poll() is not None and not self._stop.is_set():
                        log.warning("worker process %s exited with %s; starting another", p.pid, p.returncode)
                        self.workers[i] = spawn_workers(self.settings, 1, share=len(self.workers))[0]
            except Exception:  # noqa: BLE001 - a locked database must not end supervision
                log.exception("supervisor pass failed; retrying")

    def stop(self) -> None:
        from api.worker import stop_workers

        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()  # no respawn after this point
        if self.dispatcher is not None:
            self.dispatcher.stop()
        stop_workers(self.workers, store=self.store, max_attempts=self.settings.max_attempts)


def lifespan(settings: Settings, store: RunStore, *, start_workers: bool):
    """The app's lifespan: with ``start_workers``, the backend and the supervisor from start-up to shut-down.

    Without, the app only answers requests: workers started apart, or the backend in the
    supervisor process of `sphflow serve`, do the rest."""

    @asynccontextmanager
    async def run(app: FastAPI):
        backend = Backend(settings, store).start() if start_workers else None
        try:
            yield
        finally:
            if backend is not None:
                backend.stop()

    return run
