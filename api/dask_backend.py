"""Runs on a Dask distributed cluster instead of local workers.

A dispatcher thread in the service claims queued runs (worker ``dask:<scheduler>``) up
to ``dask_concurrency`` at a time and submits each as a task. The task runs the scenario
on a Dask worker and writes its trajectory to the storage the settings name
(``dask_storage``): a folder (by default the runs folder itself, for a cluster on this
machine or a shared disk, where the service reads the frames as they are written), or
an fsspec URL (``s3://bucket/prefix``) both sides reach, from which the dispatcher
copies the file into the run's folder in chunks. The task returns only where the file
is, never its bytes. While it runs, the task publishes its progress in a Dask
``Variable`` and watches another for a cancel request; the dispatcher copies progress
into the database and forwards cancels.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
from pathlib import Path

from api.progress import ProgressPace
from api.settings import Settings
from api.store import RunStore
from api.worker import run_counters, run_spec
from sphflow.run_status import CANCELLED, FAILED, RUNNING


def _variable_names(run_id: str) -> tuple[str, str]:
    return f"sphflow-progress-{run_id}", f"sphflow-cancel-{run_id}"


def _local_folder(storage: str) -> Path | None:
    """The local path a storage (or a file in it) names, or None for a remote (fsspec) URL."""
    if storage.startswith("file://"):
        return Path(storage[len("file://"):])
    return None if "://" in storage else Path(storage)


def storage_target(storage: str, run_id: str) -> str:
    """Where the run's trajectory goes in the storage."""
    return f"{storage.rstrip('/')}/{run_id}/trajectory.nc"


def run_on_dask_worker(run_id: str, spec_json: str, heartbeat_s: float, max_wall_time_s: float,
                       storage: str) -> dict:
    """The task: run the scenario into the storage, return ``{status, reason, trajectory (its URL or None)}``."""
    from distributed import Variable

    import sphflow

    progress_var, cancel_var = (Variable(n) for n in _variable_names(run_id))
    pace = ProgressPace(max_wall_time_s, heartbeat_s)

    def watch(p):
        record = pace.record(p)
        if record is None:
            return
        progress_var.set(record)
        try:
            cancel = cancel_var.get(timeout=5)
        except TimeoutError:  # the scheduler is slow to answer: no cancel seen this time
            cancel = False
        if cancel:
            raise sphflow.RunCancelled("cancelled on request while running")

    target = storage_target(storage, run_id)
    folder = _local_folder(storage)
    if folder is not None:
        path = folder / run_id / "trajectory.nc"
        path.parent.mkdir(parents=True, exist_ok=True)
        status, reason = run_spec(spec_json, path, watch)
        written = path.exists()
    else:
        import fsspec

        with tempfile.TemporaryDirectory(prefix="sphflow-dask-") as tmp:
            path = Path(tmp) / "trajectory.nc"
            status, reason = run_spec(spec_json, path, watch)
            written = path.exists()
            if written:
                with open(path, "rb") as src, fsspec.open(target, "wb") as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)  # in chunks: never the whole file in memory
    return {"status": status, "reason": reason, "trajectory": target if written else None, "wall_time": pace.elapsed()}


class DaskDispatcher:
    """Feeds queued runs to a Dask cluster and brings their results back into ``runs/``."""

    def __init__(self, settings: Settings, store: RunStore):
        from distributed import Client

        self.settings, self.store = settings, store
        self.storage = settings.dask_storage or str(store.runs_dir)
        self.client = Client(settings.dask_scheduler, timeout=30)
        # the scheduler's address names the worker (the reaper treats every dask: run as
        # lost when a service restarts: run one service per runs folder)
        self.name = f"dask:{settings.dask_scheduler}"
        self.in_flight: dict = {}  # run id -> future
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="dask-dispatcher", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop dispatching; runs still on the cluster go back to the queue (or end cancelled)."""
        self._stop.set()
        self._thread.join(timeout=30)
        for run_id, future in list(self.in_flight.items()):
            future.cancel()
            self._forget(run_id)
            self.store.requeue(run_id, self.settings.max_attempts)
        self.in_flight.clear()
        self.client.close()

    def _forget(self, run_id: str) -> None:
        from distributed import Variable

        for name in _variable_names(run_id):
            try:
                Variable(name, client=self.client).delete()
            except Exception:  # noqa: BLE001 - clean-up only
                pass

    def _submit(self, record: dict) -> None:
        from distributed import Variable

        run_id = record["id"]
        _, cancel_name = _variable_names(run_id)
        Variable(cancel_name, client=self.client).set(False)
        self.in_flight[run_id] = self.client.submit(
            run_on_dask_worker, run_id, record["spec"], self.settings.heartbeat_s,
            min(record["max_wall_time_s"], self.settings.max_wall_time_s), self.storage,
            key=f"sphflow-run-{run_id}", pure=False,
        )

    def _collect(self, run_id: str, future) -> None:
        if future.cancelled():
            self.store.finish(run_id, CANCELLED, reason="cancelled before it started on the cluster")
            return
        try:
            result = future.result()
        except Exception as exc:  # noqa: BLE001 - a lost worker or a task error fails the run
            self.store.finish(run_id, FAILED, reason=f"Dask task failed: {type(exc).__name__}: {exc}")
            return
        counters = {"wall_time": result["wall_time"]}
        if result["trajectory"]:
            path = self.store.trajectory(run_id)
            self._fetch(result["trajectory"], path)
            counters.update(run_counters(path))
        self.store.finish(run_id, result["status"], reason=result["reason"], **counters)

    def _fetch(self, source: str, path: Path) -> None:
        """Bring the task's file into the run's folder, in chunks (nothing to do when it was written there)."""
        local = _local_folder(source)  # the file itself, when the storage is a folder
        if local is not None and os.path.realpath(local) == os.path.realpath(path):
            return
        import fsspec

        part = path.with_suffix(".part")
        with fsspec.open(source, "rb") as src, open(part, "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
        part.replace(path)
        fs, _, (where,) = fsspec.get_fs_token_paths(source)
        fs.rm(where)  # the storage held it only on its way here

    def _poll(self, run_id: str) -> None:
        from distributed import Variable

        progress_name, cancel_name = _variable_names(run_id)
        try:
            p = Variable(progress_name, client=self.client).get(timeout=0.05)
        except TimeoutError:
            p = None
        if p is not None:
            stop = self.store.progress(run_id, **p)
        else:
            # not started on the cluster yet: the dispatcher vouches for it
            self.store.touch(run_id)
            record = self.store.get(run_id)
            stop = bool(record is None or record["cancel_requested"] or record["status"] != RUNNING)
            if stop:
                # no progress yet: still pending on the cluster (or compiling); drop the task
                self.in_flight[run_id].cancel()
        if stop:
            Variable(cancel_name, client=self.client).set(True)

    def _step(self, run_id: str, action, *args) -> None:
        """One dispatcher action on one run; a failure fails that run, not the dispatcher."""
        try:
            action(*args)
        except Exception as exc:  # noqa: BLE001 - recorded as the run's failure
            self.in_flight.pop(run_id, None)
            self.store.finish(run_id, FAILED, reason=f"Dask dispatcher: {type(exc).__name__}: {exc}")
            self._forget(run_id)

    def _loop(self) -> None:
        import logging

        while not self._stop.is_set():
            try:
                for run_id, future in list(self.in_flight.items()):
                    if future.done() or future.cancelled():
                        del self.in_flight[run_id]
                        self._step(run_id, self._collect, run_id, future)
                        self._forget(run_id)
                    else:
                        try:
                            self._poll(run_id)
                        except Exception:  # noqa: BLE001 - a blip; the reaper fails it if it lasts
                            logging.getLogger("sphflow.api").exception("polling run %s failed", run_id)
                while len(self.in_flight) < self.settings.dask_concurrency:
                    record = self.store.claim(self.name)
                    if record is None:
                        break
                    self._step(record["id"], self._submit, record)
            except Exception:  # noqa: BLE001 - e.g. a locked database: try again next round
                logging.getLogger("sphflow.api").exception("Dask dispatcher pass failed; retrying")
            self._stop.wait(self.settings.poll_interval_s)
