"""The run service as users run it: `sphflow serve` in its own process, real worker
processes, HTTP on loopback; restart recovery; 20 concurrent submissions; the Dask path
on a real distributed.LocalCluster. Every wait is a bounded poll.
"""

import json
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


@pytest.mark.extended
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


@pytest.mark.extended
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


@pytest.mark.extended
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


# ------------------------------------------------------------------ the service under attack (issue 16)


def api_pid(service) -> int:
    """The API process under the supervisor of `sphflow serve` (its uvicorn child)."""
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
                with open(f"/proc/{entry}/cmdline", "rb") as fh:
                    cmdline = fh.read()
            except OSError:
                continue
            if ppid == service.proc.pid and b"uvicorn" in cmdline:
                return int(entry)
    raise AssertionError("no API process under the supervisor")


def finished_run(runs) -> str:
    """A finished run in ``runs``, executed in this process as a worker would."""
    from api.settings import Settings
    from api.store import RunStore
    from api.worker import execute
    from sphflow.overrides import from_scene

    store = RunStore(runs)
    s = from_scene("hydrostatic", {**TINY["overrides"], "depth": 0.04, "width": 0.04})
    record = store.create(s.model_dump_json(), name="x", particles=1, t_end=s.t_end, max_wall_time_s=60)
    execute(store, store.claim("local:test:0"), Settings(runs_dir=runs, workers=0))
    return record["id"]


@pytest.mark.extended
def test_concurrent_reads_do_not_crash_the_service(tmp_path):
    """Eight threads reading frames, diagnostics, previews and the trajectory at once: before the
    NetCDF lock this crashed the service (exit -11) within the first few requests."""
    run_id = finished_run(tmp_path / "runs")
    service = Service(tmp_path / "runs", workers=0)
    try:
        pid = api_pid(service)
        paths = [f"/runs/{run_id}/frames/-1", f"/runs/{run_id}/frames/3?variables=x,y", f"/runs/{run_id}/diagnostics",
                 f"/runs/{run_id}/preview.png", f"/runs/{run_id}/trajectory.nc"]

        def get(path):
            with httpx.Client(base_url=service.url, timeout=60) as c:
                return c.get(path).status_code

        with ThreadPoolExecutor(8) as pool:
            codes = list(pool.map(get, paths * 16))
        assert codes == [200] * 80
        health = service.client.get("/health").json()
        assert health["restarts"] == 0 and api_pid(service) == pid
    finally:
        service.stop()


@pytest.mark.extended
def test_queue_cap_holds_under_bursts(tmp_path):
    """30 submissions at once against a cap of 5, three times: exactly 5 queued each time."""
    import threading

    service = Service(tmp_path / "runs", workers=0, max_queued=5)
    try:
        for burst in range(3):
            start = threading.Barrier(30)

            def submit(k):
                start.wait()
                with httpx.Client(base_url=service.url, timeout=60) as c:
                    return c.post("/runs", json=TINY)

            with ThreadPoolExecutor(30) as pool:
                answers = list(pool.map(submit, range(30)))
            codes = sorted(a.status_code for a in answers)
            assert codes == [202] * 5 + [429] * 25, (burst, codes)
            assert all(a.json()["code"] == "limit.queue" for a in answers if a.status_code == 429)
            assert service.client.get("/health").json()["queued"] == 5
            for a in answers:  # empty the queue for the next burst
                if a.status_code == 202:
                    assert service.client.delete(f"/runs/{a.json()['id']}").status_code == 202
        assert service.client.get("/runs", params={"status": "cancelled"}).json()["total"] == 15
    finally:
        service.stop()


@pytest.mark.extended
def test_a_crashed_api_process_is_restarted_and_its_workers_keep_their_runs(tmp_path):
    service = Service(tmp_path / "runs")
    try:
        long_id = service.client.post("/runs", json=LONG).json()["id"]
        before = service.wait(long_id, lambda r: r["status"] == "running" and r["progress"]["frames"] >= 2)
        old = api_pid(service)
        os.kill(old, signal.SIGSEGV)  # what the unserialised NetCDF reads did
        deadline = time.monotonic() + 60
        while True:
            try:
                health = service.client.get("/health").json()
                if health["restarts"] == 1:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the API process was not restarted"
            time.sleep(0.2)
        assert api_pid(service) != old
        # the run goes on, on the same worker, started once
        after = service.wait(long_id, lambda r: r["progress"]["frames"] > before["progress"]["frames"] + 2)
        assert after["status"] == "running" and after["worker"] == before["worker"] and after["started"] == before["started"]
        # a run failing with a simulation error through the service
        budget = {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "max_steps": 10}}
        failing = service.client.post("/runs", json=budget).json()["id"]
        assert service.client.delete(f"/runs/{long_id}").status_code == 202
        assert service.wait(long_id, lambda r: r["status"] != "running", 20)["status"] == "cancelled"
        failed = service.wait(failing, lambda r: r["status"] in ("succeeded", "failed"))
        assert failed["status"] == "failed" and "step budget of 10 steps" in failed["failure_reason"]
        assert download(service, failing, tmp_path).attrs["status"] == "failed"
    finally:
        service.stop()


@pytest.mark.extended
def test_supervisor_respawns_a_dead_worker_and_the_reaper_marks_the_file(tmp_path):
    service = Service(tmp_path / "runs")
    try:
        long_id = service.client.post("/runs", json=LONG).json()["id"]
        record = service.wait(long_id, lambda r: r["status"] == "running" and r["progress"]["frames"] >= 2)
        worker_pid = int(record["worker"].rsplit(":", 1)[1])
        os.kill(worker_pid, signal.SIGKILL)
        dead = service.wait(long_id, lambda r: r["status"] != "running", 30)
        assert dead["status"] == "failed" and f"worker process {worker_pid} died" in dead["failure_reason"]
        ds = download(service, long_id, tmp_path)
        assert ds.attrs["status"] == "failed" and f"worker process {worker_pid} died" in ds.attrs["failure_reason"]
        # a new worker takes the next run
        next_id = service.client.post("/runs", json=TINY).json()["id"]
        done = service.wait(next_id, lambda r: r["status"] in ("succeeded", "failed"))
        assert done["status"] == "succeeded" and not done["worker"].endswith(f":{worker_pid}")
    finally:
        service.stop()


@pytest.mark.extended
def test_two_fuzz_clients_at_once(tmp_path):
    """A cheap version of tools/fuzz_service.py: two schemathesis clients and two readers at once."""
    out = subprocess.run([sys.executable, "tools/fuzz_service.py", "--clients", "2", "--seconds", "15",
                          "--readers", "2", "--json", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300, cwd=os.path.dirname(os.path.dirname(__file__)))
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    # both clients answered (how many requests depends on the machine's load: not asserted)
    assert set(summary["per_client"]) == {"0", "1"} and min(summary["per_client"].values()) > 0, summary
    assert summary["client_exits"] == {"0": summary["passes"]}, summary
    assert summary["server_errors"] == 0 and summary["checks"].get("failure", 0) == 0, summary["failures"]
    assert summary["api_restarts"] == 0 and summary["supervisor_alive_at_end"], summary
    # a read may wait too long for a slot on a loaded machine: 503 with Retry-After, never a crash or a 500
    assert set(summary["readers"]) <= {"200", "503"} and summary["readers"]["200"] > 0, summary["readers"]


@pytest.mark.slow
@pytest.mark.parametrize("clients", [2, 8])
def test_fuzz_clients_for_five_minutes(tmp_path, clients):
    out = subprocess.run([sys.executable, "tools/fuzz_service.py", "--clients", str(clients), "--seconds", "300",
                          "--json", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=900, cwd=os.path.dirname(os.path.dirname(__file__)))
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["server_errors"] == 0 and summary["api_restarts"] == 0, summary
    assert summary["supervisor_alive_at_end"], summary


@pytest.mark.extended
def test_dask_storage_url_and_a_dying_dask_worker(tmp_path):
    """Trajectories go through the storage the client names (an fsspec URL here), never as one
    object; a Dask worker killed under a run fails that run, and the next run still goes."""
    import dask
    from distributed import Client, LocalCluster
    from fastapi.testclient import TestClient

    from api.app import create_app
    from api.settings import Settings

    storage = tmp_path / "shared"
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address=None) as cluster:
        settings = Settings(runs_dir=tmp_path / "runs", dask_scheduler=cluster.scheduler_address,
                            dask_storage=f"local://{storage}")

        def wait(http, run_id, until, timeout=120):
            deadline = time.monotonic() + timeout
            while not until(record := http.get(f"/runs/{run_id}").json()):
                assert time.monotonic() < deadline, record
                time.sleep(0.2)
            return record

        with TestClient(create_app(settings)) as http:
            run_id = http.post("/runs", json=TINY).json()["id"]
            record = wait(http, run_id, lambda r: r["status"] not in ("queued", "running"))
            assert record["status"] == "succeeded", record["failure_reason"]
            assert sphflow.open_run(tmp_path / "runs" / run_id / "trajectory.nc").sizes["time"] == 21
            assert not (storage / run_id / "trajectory.nc").exists()  # fetched, then removed from the storage
            long_id = http.post("/runs", json=LONG).json()["id"]
            wait(http, long_id, lambda r: r["progress"]["steps"] > 0)
            with Client(cluster) as client:
                (pid,) = client.run(os.getpid).values()
            os.kill(pid, signal.SIGKILL)
            dead = wait(http, long_id, lambda r: r["status"] != "running", 60)
            assert dead["status"] == "failed" and "KilledWorker" in dead["failure_reason"], dead
            # the nanny starts another worker; the dispatcher goes on with it
            again = http.post("/runs", json=TINY).json()["id"]
            assert wait(http, again, lambda r: r["status"] not in ("queued", "running"))["status"] == "succeeded"
