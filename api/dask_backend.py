"""Runs on a Dask distributed cluster instead of local workers.

A dispatcher thread in the service claims queued runs (worker ``dask:<scheduler>``) up
to ``dask_concurrency`` at a time and submits each as a task. The task runs the scenario
on a Dask worker into a temporary file and returns the file's bytes, which the
dispatcher writes into the run's folder: nothing assumes a shared filesystem. While it
runs, the task publishes its progress in a Dask ``Variable`` and watches another for a
cancel request; the dispatcher copies progress into the database and forwards cancels.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from pathlib import Path

from api.settings import Settings
from api.store import RunStore
from api.worker import run_spec


def _variable_names(run_id: str) -> tuple[str, str]:
    return f"sphflow-progress-{run_id}", f"sphflow-cancel-{run_id}"


def run_on_dask_worker(run_id: str, spec_json: str, heartbeat_s: float, max_wall_time_s: float) -> dict:
    """The task: run the scenario, return ``{status, reason, trajectory bytes}``."""
    from distributed import Variable

    import sphflow

    progress_var, cancel_var = (Variable(n) for n in _variable_names(run_id))
    t0 = time.monotonic()
    last = [0.0]

    def watch(p):
        wall = time.monotonic() - t0
        if wall > max_wall_time_s:
            raise TimeoutError(f"wall-time cap of {max_wall_time_s:g} s per run reached at t = {p.time:.4g} s")
        if time.monotonic() - last[0] < heartbeat_s:
            return
        last[0] = time.monotonic()
        eta = p.eta_seconds
        progress_var.set({"sim_time": p.time, "steps": p.steps, "frames": p.frames, "wall_time": wall,
                          "eta_s": eta if math.isfinite(eta) else None})
        if cancel_var.get(timeout=5):
            raise sphflow.RunCancelled("cancelled on request while running")

    with tempfile.TemporaryDirectory(prefix="sphflow-dask-") as tmp:
        path = Path(tmp) / "trajectory.nc"
        status, reason = run_spec(spec_json, path, watch)
        data = path.read_bytes() if path.exists() else b""
    return {"status": status, "reason": reason, "trajectory": data, "wall_time": time.monotonic() - t0}


class DaskDispatcher:
    """Feeds queued runs to a Dask cluster and brings their results back into ``runs/``."""

    def __init__(self, settings: Settings, store: RunStore):
        from distributed import Client

        self.settings, self.store = settings, store
        self.client = Client(settings.dask_scheduler, timeout=30)
        self.name = f"dask:{settings.dask_scheduler}"
        self.in_flight: dict = {}  # run id -> future
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="dask-dispatcher", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)
        self.client.close()

    def _submit(self, record: dict) -> None:
        from distributed import Variable

        run_id = record["id"]
        progress_name, cancel_name = _variable_names(run_id)
        Variable(cancel_name, client=self.client).set(False)
        self.in_flight[run_id] = self.client.submit(
            run_on_dask_worker, run_id, record["spec"], self.settings.heartbeat_s,
            min(record["max_wall_time_s"], self.settings.max_wall_time_s),
            key=f"sphflow-run-{run_id}", pure=False,
        )

    def _collect(self, run_id: str, future) -> None:
        from distributed import Variable

        try:
            result = future.result()
        except Exception as exc:  # noqa: BLE001 - a lost worker or a task error fails the run
            self.store.finish(run_id, "failed", reason=f"Dask task failed: {type(exc).__name__}: {exc}")
            return
        counters = {"wall_time": result["wall_time"]}
        if result["trajectory"]:
            path = self.store.trajectory(run_id)
            part = path.with_suffix(".part")
            part.write_bytes(result["trajectory"])
            part.replace(path)
            from sphflow.trajectory import open_run

            ds = open_run(path)
            counters.update(steps=int(ds.attrs["steps"]), frames=int(ds.attrs["frames"]),
                            sim_time=float(ds.time.values[-1]) if ds.sizes["time"] else 0.0)
        self.store.finish(run_id, result["status"], reason=result["reason"], **counters)
        for name in _variable_names(run_id):
            Variable(name, client=self.client).delete()

    def _poll(self, run_id: str) -> None:
        from distributed import Variable

        progress_name, cancel_name = _variable_names(run_id)
        try:
            p = Variable(progress_name, client=self.client).get(timeout=0.05)
        except TimeoutError:
            p = None
        if p is not None:
            cancel = self.store.progress(run_id, **p)
        else:
            record = self.store.get(run_id)
            cancel = bool(record and record["cancel_requested"])
            self.store.progress(run_id, sim_time=0.0, steps=0, frames=0, wall_time=0.0, eta_s=None)
        if cancel:
            Variable(cancel_name, client=self.client).set(True)

    def _loop(self) -> None:
        while not self._stop.is_set():
            for run_id, future in list(self.in_flight.items()):
                if future.done():
                    del self.in_flight[run_id]
                    self._collect(run_id, future)
                else:
                    self._poll(run_id)
            while len(self.in_flight) < self.settings.dask_concurrency:
                record = self.store.claim(self.name)
                if record is None:
                    break
                self._submit(record)
            self._stop.wait(self.settings.poll_interval_s)
