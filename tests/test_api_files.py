"""The record and the file agree, and a damaged file is never served as data (issue 36, items 2 and 3).

The corruption checks run in-process (the worker's ``execute`` in the test process); the stall
and kill sequences run a real worker process under the app's own supervisor (reaper included),
in the extended tier with the service's other crash checks.
"""

import os
import shutil
import signal
import time

import numpy as np
import pytest
import xarray as xr
from fastapi.testclient import TestClient

from api.app import create_app
from api.settings import Settings
from api.worker import execute
from sphflow.trajectory import run_outcome

TINY = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.05}}
LONG = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 200.0,
                                              "output_interval": 0.05}}


@pytest.fixture
def service(tmp_path):
    settings = Settings(runs_dir=tmp_path / "runs", workers=0, read_timeout_s=5)
    with TestClient(create_app(settings, start_workers=False)) as client:
        client.store, client.settings = client.app.state.store, settings
        yield client


def done_run(client) -> str:
    run_id = client.post("/runs", json=TINY).json()["id"]
    while (record := client.store.claim("local:test:0")) is not None:
        execute(client.store, record, client.settings)
    assert client.get(f"/runs/{run_id}").json()["status"] == "succeeded"
    return run_id


def _offset_of(path, values: np.ndarray) -> int:
    """Where a frame's values sit in the file (the chunk's bytes as written)."""
    at = path.read_bytes().find(values.astype("<f8").tobytes()[:256])
    assert at > 0, "the frame's bytes are not in the file"
    return at


def _damage(path, at: int, size: int = 4096, seed: int = 0) -> None:
    with open(path, "r+b") as fh:
        fh.seek(at)
        fh.write(np.random.default_rng(seed).bytes(size))


def _answers(client, run_id: str, frames: int) -> dict:
    out = {"diagnostics": client.get(f"/runs/{run_id}/diagnostics"),
           "trajectory": client.get(f"/runs/{run_id}/trajectory.nc")}
    for k in range(frames):
        out[f"frame {k}"] = client.get(f"/runs/{run_id}/frames/{k}", params={"variables": "x,y,vx,vy"})
    return out


@pytest.mark.parametrize("variable,frame", [("x", 10), ("vy", 3), ("kinetic_energy", None)])
def test_a_damaged_file_answers_an_error_never_wrong_numbers(service, tmp_path, variable, frame):
    run_id = done_run(service)
    path = service.store.trajectory(run_id)
    intact = tmp_path / "intact.nc"
    shutil.copy(path, intact)
    ds = xr.load_dataset(intact)
    good = _answers(service, run_id, ds.sizes["time"])
    values = ds[variable].values[frame] if frame is not None else ds[variable].values
    _damage(path, _offset_of(path, values))
    bad = _answers(service, run_id, ds.sizes["time"])
    wrong = []
    for name, r in bad.items():
        if r.status_code == 200:
            if r.content != good[name].content:
                wrong.append(name)
        else:
            assert r.status_code == 500 and r.json()["code"] == "trajectory.unreadable", (name, r.text)
    assert not wrong, f"200 with data that differ from the intact file: {wrong}"
    assert any(r.status_code == 500 for r in bad.values())
    problem = service.get(f"/runs/{run_id}").json()["file_problem"]
    assert problem.startswith("trajectory.unreadable") and "checksum" in problem, problem
    page = service.get(f"/dashboard/runs/{run_id}").text
    assert "trajectory.unreadable" in page  # the run's page says so too


def test_file_problem_follows_the_file(service, tmp_path):
    run_id = done_run(service)
    path = service.store.trajectory(run_id)
    keep = tmp_path / "keep.nc"
    shutil.copy(path, keep)
    path.unlink()
    assert service.get(f"/runs/{run_id}/frames/-1").status_code == 410
    assert service.get(f"/runs/{run_id}").json()["file_problem"].startswith("trajectory.missing")
    shutil.copy(keep, path)  # restored
    assert service.get(f"/runs/{run_id}").json()["file_problem"] == ""
    path.write_bytes(b"\0" * 4096)  # broken, with no read since
    assert service.get(f"/runs/{run_id}").json()["file_problem"].startswith("trajectory.unreadable")
    shutil.copy(keep, path)
    assert service.get(f"/runs/{run_id}").json()["file_problem"] == ""
    assert service.get(f"/runs/{run_id}/frames/-1").status_code == 200


# --- a real worker process, stalled and killed ---------------------------------------------------

@pytest.fixture
def supervised(tmp_path):
    """The app with one real worker process and its supervisor (reaper every 2 s), silent after 3 s."""
    settings = Settings(runs_dir=tmp_path / "runs", workers=1, threads_per_worker=1, warmup="none",
                        heartbeat_s=0.2, stale_after_s=3.0, read_timeout_s=5)
    with TestClient(create_app(settings, start_workers=True)) as client:
        client.store = client.app.state.store
        yield client


def _wait(what, predicate, seconds=120.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        got = predicate()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError(f"{what}: not within {seconds:.0f} s")


def _agree(client, run_id: str) -> tuple[dict, dict]:
    record = client.get(f"/runs/{run_id}").json()
    outcome = run_outcome(client.store.trajectory(run_id))
    return record, outcome


def _after_the_worker_ends_it(client, run_id: str) -> None:
    """Wait until the worker that held ``run_id`` has taken a next run (it is done with this one)."""
    nxt = client.post("/runs", json=TINY).json()["id"]
    _wait("the next run claimed", lambda: client.get(f"/runs/{nxt}").json()["status"] != "queued")


@pytest.mark.extended
def test_a_stalled_worker_leaves_record_and_file_agreeing(supervised):
    run_id = supervised.post("/runs", json=LONG).json()["id"]
    running = _wait("running with frames", lambda: (r := supervised.get(f"/runs/{run_id}").json())["status"] ==
                    "running" and r["progress"]["frames"] >= 3 and r)
    pid = int(running["worker"].rsplit(":", 1)[1])
    os.kill(pid, signal.SIGSTOP)
    try:
        _wait("reaped", lambda: supervised.get(f"/runs/{run_id}").json()["status"] == "failed", 60)
    finally:
        os.kill(pid, signal.SIGCONT)
    _after_the_worker_ends_it(supervised, run_id)
    record, outcome = _agree(supervised, run_id)
    assert record["status"] == "failed" and "fell silent" in record["failure_reason"]
    assert outcome["attrs"]["status"] == record["status"], outcome["attrs"]["status"]
    assert outcome["attrs"]["failure_reason"] == record["failure_reason"]
    assert outcome["frames"] == record["progress"]["frames"]


@pytest.mark.extended
def test_a_killed_worker_leaves_record_and_file_agreeing(supervised):
    run_id = supervised.post("/runs", json=LONG).json()["id"]
    path = supervised.store.trajectory(run_id)

    def ahead():  # the file holds frames the record has not counted yet
        r = supervised.get(f"/runs/{run_id}").json()
        return r["status"] == "running" and path.is_file() and run_outcome(path)["frames"] > r["progress"]["frames"] \
            and r

    running = _wait("file ahead of the record", ahead)
    os.kill(int(running["worker"].rsplit(":", 1)[1]), signal.SIGKILL)
    _wait("reaped", lambda: supervised.get(f"/runs/{run_id}").json()["status"] == "failed", 60)
    record, outcome = _agree(supervised, run_id)
    assert "died" in record["failure_reason"]
    assert outcome["attrs"]["status"] == "failed" and outcome["attrs"]["failure_reason"] == record["failure_reason"]
    assert outcome["frames"] == record["progress"]["frames"], (outcome["frames"], record["progress"])
    assert record["progress"]["sim_time_s"] == pytest.approx(outcome["time"])
