"""The run service as users run it: `sphflow serve` in its own process, real worker
processes, HTTP on loopback; restart recovery; 20 concurrent submissions; the Dask path
on a real distributed.LocalCluster. Every wait is a bounded poll.
"""

import os
import signal
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
import xarray as xr

import sphflow

TINY = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.05}}
# long enough to be caught running, cancelled or killed
LONG = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 200.0,
                                              "output_interval": 0.05}}


@pytest.fixture(scope="module", autouse=True)
def compiled():
    """Compile (or load) the engine once here, so worker processes start from the disk cache."""
    sphflow.run(sphflow.scenes.hydrostatic(depth=0.02, width=0.02, dx=0.002, t_end=0.002))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    """`sphflow serve` in a subprocess on a loopback port."""

    def __init__(self, runs_dir, workers=1, **env):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        environment = {**os.environ, **{f"SPHFLOW_{k.upper()}": str(v) for k, v in env.items()}}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sphflow.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port),
             "--runs-dir", str(runs_dir), "--workers", str(workers)], env=environment)
        self.client = httpx.Client(base_url=self.url, timeout=30)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if self.client.get("/health").status_code == 200:
                    return
            except httpx.TransportError:
                time.sleep(0.2)
        self.stop()
        raise RuntimeError("the service did not answer within 60 s")

    def wait(self, run_id, until, timeout=120.0):
        """Poll the run until ``until(record)`` holds; returns the record."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            record = self.client.get(f"/runs/{run_id}").json()
            if until(record):
                return record
            time.sleep(0.2)
        raise AssertionError(f"run {run_id} did not get there in {timeout} s: {record}")

    def stop(self, sig=signal.SIGTERM):
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(60)


def download(service, run_id, tmp_path):
    r = service.client.get(f"/runs/{run_id}/trajectory.nc")
    assert r.status_code == 200
    path = tmp_path / f"{run_id}.nc"
    path.write_bytes(r.content)
    return xr.load_dataset(path)


def test_end_to_end_submit_poll_download(tmp_path):
    service = Service(tmp_path / "runs")
    try:
        r = service.client.post("/runs", json=TINY)
        assert r.status_code == 202
        run_id = r.json()["id"]
        record = service.wait(run_id, lambda r: r["status"] in ("succeeded", "failed"))
        assert record["status"] == "succeeded", record["failure_reason"]
        assert record["worker"].startswith("local:") and record["progress"]["fraction"] == 1.0
        ds = download(service, run_id, tmp_path)
        assert ds.attrs["status"] == "succeeded" and ds.sizes["particle"] == 232 and ds.sizes["time"] == 21
        # the file is the run's own, in its folder under runs/
        assert (tmp_path / "runs" / run_id / "trajectory.nc").exists()
    finally:
        service.stop()


def test_cancel_running_run_stops_within_seconds_and_keeps_frames(tmp_path):
    service = Service(tmp_path / "runs")
    try:
        run_id = service.client.post("/runs", json=LONG).json()["id"]
        running = service.wait(run_id, lambda r: r["status"] == "running" and r["progress"]["frames"] >= 3)
        assert running["progress"]["seconds_left"] is None or running["progress"]["seconds_left"] > 0
        # a valid file of the frames so far while it runs
        partial = download(service, run_id, tmp_path)
        assert partial.attrs["status"] == "running" and partial.sizes["time"] >= 2
        t0 = time.monotonic()
        assert service.client.post(f"/runs/{run_id}/cancel").status_code == 202
        record = service.wait(run_id, lambda r: r["status"] != "running", timeout=20)
        assert record["status"] == "cancelled" and time.monotonic() - t0 < 10
        ds = download(service, run_id, tmp_path)
        assert ds.attrs["status"] == "cancelled" and ds.sizes["time"] >= partial.sizes["time"]
        assert ds.time.values[-1] < 200.0
    finally:
        service.stop()


def test_restart_after_a_worker_dies_loses_nothing(tmp_path):
    runs = tmp_path / "runs"
    first = Service(runs)
    long_id = first.client.post("/runs", json=LONG).json()["id"]
    queued_id = first.client.post("/runs", json=TINY).json()["id"]
    record = first.wait(long_id, lambda r: r["status"] == "running" and r["progress"]["frames"] >= 2)
    worker_pid = int(record["worker"].rsplit(":", 1)[1])
    # the worker dies hard, then the service (a worker whose service is gone would
    # requeue its run by itself: the worker goes first so that cannot happen here)
    os.kill(worker_pid, signal.SIGKILL)
    first.stop(signal.SIGKILL)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and os.path.exists(f"/proc/{worker_pid}"):
        time.sleep(0.1)  # an orphan is reaped by init
    second = Service(runs)
    try:
        dead = second.client.get(f"/runs/{long_id}").json()
        assert dead["status"] == "failed" and f"worker process {worker_pid} died" in dead["failure_reason"]
        # its frames up to the crash are still a valid file
        assert download(second, long_id, tmp_path).sizes["time"] >= 2
        done = second.wait(queued_id, lambda r: r["status"] in ("succeeded", "failed"))
        assert done["status"] == "succeeded"
    finally:
        second.stop()


def test_worker_alone_and_graceful_stop_requeues(tmp_path):
    """`sphflow worker` beside a service without workers; SIGTERM puts its run back in the queue."""
    runs = tmp_path / "runs"
    service = Service(runs, workers=0)
    try:
        def worker():
            return subprocess.Popen([sys.executable, "-m", "sphflow.cli", "worker", "--runs-dir", str(runs)])

        run_id = service.client.post("/runs", json=LONG).json()["id"]
        first = worker()
        service.wait(run_id, lambda r: r["status"] == "running" and r["progress"]["frames"] >= 2)
        first.send_signal(signal.SIGTERM)
        assert first.wait(30) == 0
        again = service.client.get(f"/runs/{run_id}").json()
        assert again["status"] == "queued" and again["started"] is None
        second = worker()
        try:
            service.wait(run_id, lambda r: r["status"] == "running" and r["worker"].endswith(f":{second.pid}"))
            assert service.client.delete(f"/runs/{run_id}").status_code == 202
            assert service.wait(run_id, lambda r: r["status"] != "running", 20)["status"] == "cancelled"
        finally:
            second.terminate()
            second.wait(30)
    finally:
        service.stop()


def test_twenty_concurrent_submissions_none_lost(tmp_path):
    service = Service(tmp_path / "runs", workers=2, threads_per_worker=1)
    try:
        def submit(k):
            body = {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "name": f"run-{k}", "t_end": 0.01}}
            return service.client.post("/runs", json=body)

        with ThreadPoolExecutor(20) as pool:
            answers = list(pool.map(submit, range(20)))
        assert [a.status_code for a in answers] == [202] * 20
        ids = {a.json()["id"] for a in answers}
        assert len(ids) == 20
        listed = service.client.get("/runs", params={"limit": 100}).json()
        assert listed["total"] == 20 and {r["id"] for r in listed["runs"]} == ids
        for run_id in ids:
            assert service.wait(run_id, lambda r: r["status"] in ("succeeded", "failed"), 180)["status"] == "succeeded"
        names = sorted(service.client.get(f"/runs/{i}").json()["name"] for i in ids)
        assert names == sorted(f"run-{k}" for k in range(20))
        # each was claimed exactly once, by one of the two workers
        from api.store import RunStore

        store = RunStore(tmp_path / "runs")
        assert [store.get(i)["attempts"] for i in ids] == [1] * 20
        workers = {store.get(i)["worker"] for i in ids}
        assert 1 <= len(workers) <= 2
    finally:
        service.stop()


def test_dask_cluster_runs_and_sweeps(tmp_path):
    from distributed import Client, LocalCluster
    from fastapi.testclient import TestClient

    from api.app import create_app
    from api.settings import Settings

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        settings = Settings(runs_dir=tmp_path / "runs", dask_scheduler=cluster.scheduler_address)
        with TestClient(create_app(settings)) as http:
            assert http.get("/health").json()["backend"] == cluster.scheduler_address
            run_id = http.post("/runs", json=TINY).json()["id"]
            deadline = time.monotonic() + 120
            while (record := http.get(f"/runs/{run_id}").json())["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, record
                time.sleep(0.2)
            assert record["status"] == "succeeded", record["failure_reason"]
            assert record["worker"] == f"dask:{cluster.scheduler_address}"
            # the result came back into the run's folder
            ds = sphflow.open_run(tmp_path / "runs" / run_id / "trajectory.nc")
            assert ds.attrs["status"] == "succeeded" and ds.sizes["particle"] == 232
            # progress and cancel travel through the cluster too
            long_id = http.post("/runs", json=LONG).json()["id"]
            deadline = time.monotonic() + 120
            while (record := http.get(f"/runs/{long_id}").json())["progress"]["steps"] == 0:
                assert time.monotonic() < deadline, record
                time.sleep(0.2)
            assert http.post(f"/runs/{long_id}/cancel").status_code == 202
            deadline = time.monotonic() + 30
            while (record := http.get(f"/runs/{long_id}").json())["status"] == "running":
                assert time.monotonic() < deadline, record
                time.sleep(0.2)
            assert record["status"] == "cancelled" and record["progress"]["frames"] >= 1
            assert sphflow.open_run(tmp_path / "runs" / long_id / "trajectory.nc").attrs["status"] == "cancelled"

        with Client(cluster) as client:
            grid = {"dx": [0.002, 0.004], "t_end": [0.01, 0.02]}
            summary = sphflow.sweep("hydrostatic", grid, overrides={"depth": 0.02, "width": 0.02}, client=client)
        assert dict(summary.sizes) == {"dx": 2, "t_end": 2}
        assert (summary.status.values == "succeeded").all()
        assert summary.sim_time_s.sel(t_end=0.02).values == pytest.approx([0.02, 0.02])
        assert (summary.particles.sel(dx=0.004) < summary.particles.sel(dx=0.002)).all()
