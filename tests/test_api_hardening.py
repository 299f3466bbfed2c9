"""The service against a hostile client, in-process (issue 16): caps, broken files, locked
files, token modes, strict numbers, attempts, the reaper, sweeps with failed points.

Runs are executed by calling the worker's ``execute`` in the test process, as in
tests/test_api.py; the process-level attacks (concurrent reads, bursts, the supervisor)
are in tests/test_service.py.
"""

import fcntl
import json
import os
import shutil
import socket
import threading
import time

import netCDF4
import pytest
import xarray as xr
from fastapi.testclient import TestClient

from api.app import create_app
from api.lifecycle import reap
from api.settings import Settings
from api.store import RunStore
from api.worker import execute
from sphflow.netcdf_stream import layout, stream
from sphflow.trajectory import run_outcome

TINY = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.05}}
LONG = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 200.0,
                                              "output_interval": 0.05}}
AUTH = {"Authorization": "Bearer s3cret"}


def make_service(tmp_path, **kw):
    base = dict(runs_dir=tmp_path / "runs", workers=0, max_queued=50, max_particles=5000, max_steps=1_000_000,
                max_wall_time_s=600, read_timeout_s=0.5)
    settings = Settings(**{**base, **kw})
    app = create_app(settings, start_workers=False)
    client = TestClient(app)
    client.store, client.settings = app.state.store, settings
    return client


@pytest.fixture
def service(tmp_path):
    with make_service(tmp_path) as client:
        yield client


def run_queued(client):
    while (record := client.store.claim("local:test:0")) is not None:
        execute(client.store, record, client.settings)


def done_run(client, body=TINY):
    run_id = client.post("/runs", json=body, headers=AUTH).json()["id"]
    run_queued(client)
    assert client.get(f"/runs/{run_id}", headers=AUTH).json()["status"] == "succeeded"
    return run_id


# ------------------------------------------------------------------ caps


def test_output_interval_frames_and_bytes_are_capped_naming_the_field(tmp_path):
    with make_service(tmp_path, max_frames=500, max_run_bytes=5_000_000) as service:
        r = service.post("/runs", json={"scene": "hydrostatic", "overrides": {**TINY["overrides"],
                                                                            "output_interval": 1e-9}})
        assert r.status_code == 422, r.text
        err = r.json()["detail"][0]
        assert err["loc"] == ["body", "overrides", "output_interval"] and err["type"] == "limit.output_interval"
        # above the smallest interval, but too many frames
        r = service.post("/runs", json={"scene": "hydrostatic", "overrides": {**TINY["overrides"],
                                                                            "output_interval": 1e-5}})
        assert r.status_code == 422 and r.json()["detail"][0]["type"] == "limit.frames", r.text
        assert "5,002 frames" in r.json()["detail"][0]["msg"]
        # a full spec names the same field
        spec = service.get("/scenes").json()["hydrostatic"]["spec"]
        spec["output_interval"] = 1e-9
        r = service.post("/runs", json=spec)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "output_interval"]
        # 402 frames of 232 particles x 10 variables (8 MB): past 5 MB
        r = service.post("/runs", json={"scene": "hydrostatic", "overrides": {**TINY["overrides"], "t_end": 0.4,
                                                                            "output_interval": 0.001}})
        assert r.status_code == 422 and r.json()["detail"][0]["type"] == "limit.bytes", r.text
        assert r.json()["detail"][0]["loc"] == ["body", "overrides", "output_interval"]
        # fewer fields fit
        r = service.post("/runs", json={"scene": "hydrostatic", "overrides": {
            **TINY["overrides"], "t_end": 0.4, "output_interval": 0.001, "output_fields": ["density"]}})
        assert r.status_code == 202, r.text
        run_id = r.json()["id"]
        assert service.store.reserved_bytes() == service.store.get(run_id)["est_bytes"] > 0
        assert service.get("/runs").json()["total"] == 1
        # many small frames: the bound holds HDF5's own index of them too
        run_queued(service)
        assert service.get(f"/runs/{run_id}").json()["progress"]["frames"] == 401
        assert service.store.trajectory(run_id).stat().st_size <= service.store.get(run_id)["est_bytes"]


def test_disk_budget_refuses_submissions_when_full(tmp_path):
    with make_service(tmp_path, disk_budget_bytes=3_500_000) as service:
        # each TINY run may write up to ~1.5 MB (22 frames, file structure included)
        answers = [service.post("/runs", json=TINY) for _ in range(4)]
        assert [a.status_code for a in answers] == [202, 202, 429, 429], [a.text for a in answers]
        refused = answers[2].json()
        assert refused["code"] == "limit.disk" and "disk budget" in refused["detail"]
        assert service.get("/runs").json()["total"] == 2
        # runs that end free their reservation; what they wrote counts instead, and is within it
        run_queued(service)
        assert service.store.reserved_bytes() == 0
        for run in service.get("/runs").json()["runs"]:
            assert 0 < service.store.trajectory(run["id"]).stat().st_size <= service.store.get(run["id"])["est_bytes"]
        # an attacker submitting until refused, round after round: the folder never passes its budget
        for _ in range(10):
            accepted = sum(service.post("/runs", json=TINY).status_code == 202 for _ in range(5))
            run_queued(service)
            assert service.store.bytes_on_disk() <= service.settings.disk_budget_bytes
            if accepted == 0:
                break
        assert accepted == 0 and service.get("/runs").json()["total"] >= 3
    # the file system's own free space: a reserve larger than any disk refuses everything
    with make_service(tmp_path / "full", disk_reserve_bytes=10**18) as service:
        r = service.post("/runs", json=TINY)
        assert r.status_code == 429 and r.json()["code"] == "limit.disk"
        assert not any(p.is_dir() for p in (tmp_path / "full" / "runs").iterdir())  # no folder left behind


def test_sweep_particles_counted_before_any_point_is_built(tmp_path):
    with make_service(tmp_path, max_sweep_particles=1000) as service:
        r = service.post("/sweeps", json={"base": TINY, "grid": {"name": [f"p{k}" for k in range(200)]}})
        assert r.status_code == 422 and r.json()["detail"][0]["type"] == "limit.sweep_particles", r.text
        assert service.get("/runs").json()["total"] == 0
        small = service.post("/sweeps", json={"base": TINY, "grid": {"name": ["a", "b"]}})
        assert small.status_code == 202
    # a sweep is queued all or none: past the queue cap, nothing is stored
    with make_service(tmp_path / "q", max_queued=3) as service:
        r = service.post("/sweeps", json={"base": TINY, "grid": {"name": ["a", "b", "c", "d"]}})
        assert r.status_code == 429 and r.json()["code"] == "limit.queue" and r.headers["retry-after"] == "10"
        assert service.get("/runs").json()["total"] == 0


# ------------------------------------------------------------------ broken and missing files


def _corrupt(path, how):
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif how == "zeroed":
        path.write_bytes(b"\0" * path.stat().st_size)
    elif how == "random":
        path.write_bytes(os.urandom(path.stat().st_size))
    elif how == "directory":
        path.unlink()
        path.mkdir()
    elif how == "no variables":
        with netCDF4.Dataset(path, "w") as nc:
            nc.createDimension("time", None)


@pytest.mark.parametrize("how", ["truncated", "zeroed", "random", "directory", "no variables"])
def test_broken_file_answers_a_stable_code_and_the_record_says_it(service, how):
    run_id = done_run(service)
    _corrupt(service.store.trajectory(run_id), how)
    expected = "trajectory.not_a_file" if how == "directory" else "trajectory.unreadable"
    for url in ("trajectory.nc", "frames/0", "diagnostics", "preview.png"):
        r = service.get(f"/runs/{run_id}/{url}")
        assert r.status_code == 500, (how, url, r.status_code)
        body = r.json()
        assert body["code"] == expected and run_id in body["detail"], body
        assert "Traceback" not in r.text and str(service.store.runs_dir) not in r.text
    record = service.get(f"/runs/{run_id}").json()
    assert record["file_problem"].startswith(expected) and record["status"] == "succeeded"


def test_missing_file_or_folder_is_gone_not_yet(service):
    first, second = done_run(service), done_run(service)
    service.store.trajectory(first).unlink()
    r = service.get(f"/runs/{first}/frames/-1")
    assert r.status_code == 410 and r.json()["code"] == "trajectory.missing" and "21 frames" in r.json()["detail"]
    shutil.rmtree(service.store.folder(second))
    r = service.get(f"/runs/{second}/trajectory.nc")
    assert r.status_code == 410 and "folder" in r.json()["detail"]
    assert "trajectory.missing" in service.get(f"/runs/{second}").json()["file_problem"]
    queued = service.post("/runs", json=TINY).json()["id"]
    r = service.get(f"/runs/{queued}/diagnostics")
    assert r.status_code == 404 and "no trajectory yet" in r.json()["detail"]


def test_download_is_a_consistent_stream_of_the_frames_written(service, tmp_path):
    run_id = done_run(service)
    path = service.store.trajectory(run_id)
    r = service.get(f"/runs/{run_id}/trajectory.nc")
    assert r.status_code == 200 and int(r.headers["content-length"]) == len(r.content)
    (tmp_path / "d.nc").write_bytes(r.content)
    xr.testing.assert_identical(xr.load_dataset(tmp_path / "d.nc"), xr.load_dataset(path))
    assert not list(path.parent.glob(".snapshot-*"))  # no copy on the server
    # frames appended after the download began are not in it: the header fixes the count
    lay = layout(path)
    chunks = stream(path, lay)
    head = next(chunks)
    with netCDF4.Dataset(path, "a") as nc:
        n = len(nc.dimensions["time"])
        nc["time"][n] = 99.0
        nc.setncatts({"status": "running"})
    (tmp_path / "s.nc").write_bytes(head + b"".join(chunks))
    ds = xr.load_dataset(tmp_path / "s.nc")
    assert ds.sizes["time"] == n and ds.attrs["status"] == "succeeded" and run_outcome(path)["frames"] == n + 1


def test_locked_file_answers_503_and_the_service_stays_responsive(service):
    run_id = done_run(service)
    lock = open(f"{service.store.trajectory(run_id)}.lock", "a+")
    fcntl.flock(lock, fcntl.LOCK_EX)  # a writer holding the file (another open file: flock conflicts)
    try:
        answers = []

        def read(url):
            answers.append(service.get(f"/runs/{run_id}/{url}"))

        threads = [threading.Thread(target=read, args=(u,)) for u in ["trajectory.nc", "frames/0", "diagnostics",
                                                                      "preview.png"] * 12]
        for t in threads:
            t.start()
        # 48 reads wait on the lock, yet the records and /health answer
        assert service.get("/health").status_code == 200
        assert service.get(f"/runs/{run_id}").json()["status"] == "succeeded"
        for t in threads:
            t.join(60)
        assert len(answers) == 48
        assert {a.status_code for a in answers} == {503}
        assert all(a.headers["retry-after"] == "2" for a in answers)
        assert {a.json()["code"] for a in answers} <= {"trajectory.busy", "reads.busy"}
    finally:
        fcntl.flock(lock, fcntl.LOCK_UN)
        lock.close()
    assert service.get(f"/runs/{run_id}/frames/0").status_code == 200
    assert service.get(f"/runs/{run_id}").json()["file_problem"] == ""  # busy is no problem of the file


# ------------------------------------------------------------------ token modes


def test_token_is_checked_before_the_body(tmp_path):
    with make_service(tmp_path, token="s3cret") as service:
        for body in (b"{", b'{"scene": 5}', b"[]"):
            r = service.post("/runs", content=body, headers={"content-type": "application/json"})
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", body
        r = service.post("/sweeps", json={"base": TINY, "grid": {"dx": [0.002]}})
        assert r.status_code == 401
        assert service.post("/sweeps", json={"base": TINY, "grid": {"dx": [0.002]}}, headers=AUTH).status_code == 202
        assert service.post("/runs", content=b"{", headers={**AUTH, "content-type": "application/json"}).status_code == 400


def test_writes_only_mode_hides_the_worker_from_callers_without_the_token(tmp_path):
    with make_service(tmp_path, token="s3cret") as service:
        run_id = done_run(service)
        assert service.get(f"/runs/{run_id}").json()["worker"] == "local"
        assert service.get("/runs").json()["runs"][0]["worker"] == "local"
        assert service.get(f"/runs/{run_id}", headers=AUTH).json()["worker"] == "local:test:0"
        assert service.get(f"/runs/{run_id}/diagnostics").status_code == 200  # reads open


def test_token_reads_mode_protects_every_read_but_health(tmp_path):
    with make_service(tmp_path, token="s3cret", token_reads=True) as service:
        run_id = done_run(service)
        for url in ("/runs", f"/runs/{run_id}", f"/runs/{run_id}/trajectory.nc", f"/runs/{run_id}/frames/0",
                    f"/runs/{run_id}/diagnostics", f"/runs/{run_id}/preview.png", "/scenes", "/schema"):
            assert service.get(url).status_code == 401, url
            assert service.get(url, headers=AUTH).status_code == 200, url
        assert service.get("/health").status_code == 200 and service.get("/openapi.json").status_code == 200
        sweep = service.post("/sweeps", json={"base": TINY, "grid": {"dx": [0.002]}}, headers=AUTH).json()
        assert service.get(f"/sweeps/{sweep['id']}").status_code == 401
        assert service.get(f"/sweeps/{sweep['id']}/summary.nc").status_code == 401
        assert service.get(f"/sweeps/{sweep['id']}", headers=AUTH).status_code == 200


# ------------------------------------------------------------------ numbers and fields


@pytest.mark.parametrize("overrides,field", [
    ({"t_end": "1e-2"}, "t_end"),
    ({"dx": "0.002"}, "dx"),
    ({"numerics.cfl": "0.1"}, "cfl"),
    ({"cfl": "0.1"}, "cfl"),
    ({"dx": 1e308}, "dx"),
])
def test_numbers_are_strict_and_errors_name_the_field(service, overrides, field):
    r = service.post("/runs", json={"scene": "hydrostatic", "overrides": {**TINY["overrides"], **overrides}})
    assert r.status_code == 422, r.text
    assert any(e["loc"][-1] == field for e in r.json()["detail"]), r.json()


def test_nan_is_refused_naming_the_field_never_a_500(service):
    raw = json.dumps({"scene": "poiseuille", "overrides": {"body_force": float("nan")}})
    r = service.post("/runs", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "overrides", "body_force"], r.text
    spec = service.get("/scenes").json()["couette"]["spec"]
    spec["gravity"] = [float("nan"), 0.0]
    r = service.post("/runs", content=json.dumps(spec), headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "gravity"] and r.json()["detail"][0]["input"]
    spec["gravity"] = [0.0, -9.81, 0.0]
    r = service.post("/runs", json=spec)
    assert r.json()["detail"][0]["loc"] == ["body", "gravity"]
    spec["gravity"] = None
    spec["t_end"] = "0.01"
    r = service.post("/runs", json=spec)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "t_end"]


def test_405_names_every_method_of_the_path(service):
    r = service.put("/runs/0123456789abcdef0123456789abcdef")
    assert r.status_code == 405 and set(r.headers["allow"].split(", ")) == {"GET", "DELETE"}
    r = service.put("/runs")
    assert set(r.headers["allow"].split(", ")) == {"GET", "POST"}


# ------------------------------------------------------------------ runs that fail, stop or go silent


def test_simulation_error_and_wall_time_cap_fail_the_run_with_the_reason(service):
    budget = service.post("/runs", json={"scene": "hydrostatic",
                                         "overrides": {**TINY["overrides"], "max_steps": 10}}).json()["id"]
    capped = service.post("/runs", json=LONG, params={"max_wall_time_s": 1.0}).json()["id"]
    run_queued(service)
    failed = service.get(f"/runs/{budget}").json()
    assert failed["status"] == "failed" and "step budget of 10 steps" in failed["failure_reason"]
    assert failed["progress"]["steps"] == 10
    assert xr.load_dataset(service.store.trajectory(budget)).attrs["status"] == "failed"
    slow = service.get(f"/runs/{capped}").json()
    assert slow["status"] == "failed" and "wall-time cap of 1 s" in slow["failure_reason"]
    assert slow["progress"]["frames"] >= 1
    assert service.get(f"/runs/{capped}/diagnostics").status_code == 200


def test_sweep_with_failed_points(service, tmp_path):
    grid = {"max_steps": [10, 1_000_000]}
    sweep = service.post("/sweeps", json={"base": TINY, "grid": grid}).json()
    run_queued(service)
    assert service.get(f"/sweeps/{sweep['id']}").json()["status_counts"] == {"failed": 1, "succeeded": 1}
    (tmp_path / "s.nc").write_bytes(service.get(sweep["summary"]).content)
    ds = xr.load_dataset(tmp_path / "s.nc")
    assert list(ds.status.values) == ["failed", "succeeded"]
    assert "step budget" in str(ds.failure_reason.values[0]) and ds.steps.values[0] == 10


def test_retries_are_capped(tmp_path):
    store = RunStore(tmp_path / "runs")
    run_id = store.create("{}", name="x", particles=1, t_end=1.0, max_wall_time_s=10)["id"]
    for attempt in (1, 2):
        assert store.claim("local:test:0")["attempts"] == attempt
        assert store.requeue(run_id, max_attempts=3) == "queued"
    assert store.claim("local:test:0")["attempts"] == 3
    assert store.requeue(run_id, max_attempts=3) == "failed"
    assert "stopped 3 times" in store.get(run_id)["failure_reason"] and store.claim("local:test:0") is None


def test_reaper_fails_silent_and_dead_workers_and_marks_their_files(service):
    source = service.store.trajectory(done_run(service))
    settings = service.settings.model_copy(update={"stale_after_s": 5.0})
    ids = [service.post("/runs", json=TINY).json()["id"] for _ in range(3)]
    # silent: on another host, its last beat 10 s ago; fresh: another host, beating; dead: this host, no process
    silent, fresh, dead = (service.store.claim(w)["id"] for w in ("remote:elsewhere:1", "local:test:0",
                                                                   f"local:{socket.gethostname()}:999999999"))
    assert [silent, fresh, dead] == ids
    for run_id in ids:
        shutil.copy(source, service.store.trajectory(run_id))
        with netCDF4.Dataset(service.store.trajectory(run_id), "a") as nc:
            nc.setncatts({"status": "running"})
    with service.store._connect() as db:  # the remote worker last beat 10 s ago
        db.execute("UPDATE runs SET heartbeat = ? WHERE id = ?", (time.time() - 10, silent))
    assert sorted(reap(settings, service.store)) == sorted([silent, dead])
    assert "fell silent for over 5 s" in service.store.get(silent)["failure_reason"]
    assert "worker process 999999999 died" in service.store.get(dead)["failure_reason"]
    for run_id, status in ((silent, "failed"), (dead, "failed"), (fresh, "running")):
        attrs = run_outcome(service.store.trajectory(run_id))["attrs"]
        assert attrs["status"] == status, run_id
    assert "fell silent" in run_outcome(service.store.trajectory(silent))["attrs"]["failure_reason"]


def test_an_older_database_gains_the_new_columns_and_keeps_its_runs(tmp_path):
    import sqlite3

    from api.store import _SCHEMA

    runs = tmp_path / "runs"
    runs.mkdir()
    old_schema = _SCHEMA.replace("sweep_index INTEGER,\n    est_bytes INTEGER NOT NULL DEFAULT 0,  -- the admission's "
                                    "bound on the trajectory's size [bytes]\n    file_problem TEXT NOT NULL DEFAULT ''  "
                                    "-- what a read found wrong with the run's file, if anything", "sweep_index INTEGER")
    assert "est_bytes" not in old_schema
    with sqlite3.connect(runs / "runs.sqlite") as db:
        db.executescript(old_schema)
        db.execute("INSERT INTO runs (id, seq, status, name, spec, particles, t_end, max_wall_time_s, created) "
                   "VALUES (?, 1, 'succeeded', 'old', '{}', 7, 1.0, 10.0, 0.0)", ("a" * 32,))
    store = RunStore(runs)
    record = store.get("a" * 32)
    assert record["name"] == "old" and record["particles"] == 7
    assert record["est_bytes"] == 0 and record["file_problem"] == "" and record["compile_s"] is None
