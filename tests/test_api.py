"""The run service in-process (FastAPI TestClient): validation, limits, access, results.

Runs here are executed by calling the worker's ``execute`` in the test process, so the
read endpoints are checked against a real trajectory without starting processes
(tests/test_service.py covers the worker processes, restarts and Dask).
"""

import json

import pytest
import xarray as xr
from fastapi.testclient import TestClient

from api.app import create_app
from api.settings import Settings
from api.worker import execute

TINY = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.05}}


@pytest.fixture
def service(tmp_path):
    settings = Settings(runs_dir=tmp_path / "runs", workers=0, max_queued=5, max_particles=5000,
                        max_steps=1_000_000, max_request_bytes=20_000, max_wall_time_s=600)
    app = create_app(settings, start_workers=False)
    with TestClient(app) as client:
        client.store = app.state.store
        client.settings = settings
        yield client


def run_queued(client):
    """Execute every queued run as a worker would."""
    while (record := client.store.claim("local:test:0")) is not None:
        execute(client.store, record, client.settings)


def test_health_scenes_schema(service):
    h = service.get("/health").json()
    assert h["status"] == "ok" and h["queued"] == 0
    scenes = service.get("/scenes").json()
    assert {"hydrostatic", "poiseuille", "couette", "dam_break", "slump", "melting", "debris_flow"} <= set(scenes)
    assert scenes["dam_break"]["spec"]["name"] == "dam_break" and "dx" in scenes["dam_break"]["parameters"]
    schema = service.get("/schema").json()
    assert schema["title"] == "Scenario" and "dx" in schema["properties"]
    # every field of the spec is described in the OpenAPI document
    openapi = service.get("/openapi.json").json()
    numerics = openapi["components"]["schemas"]["Numerics"]["properties"]
    assert all(p.get("description") for p in numerics.values())


def open_bytes(content, tmp_path, name="download.nc"):
    """What a user does with a download: save it, open it in xarray."""
    path = tmp_path / name
    path.write_bytes(content)
    return xr.load_dataset(path)


def test_submit_scene_runs_and_serves_results(service, tmp_path):
    r = service.post("/runs", json=TINY)
    assert r.status_code == 202, r.text
    run = r.json()
    assert r.headers["location"] == f"/runs/{run['id']}" and run["status"] == "queued"
    assert run["particles"] == 232
    assert service.get(f"/runs/{run['id']}/trajectory.nc").status_code == 404  # nothing yet
    run_queued(service)
    done = service.get(f"/runs/{run['id']}").json()
    assert done["status"] == "succeeded", done["failure_reason"]
    assert done["progress"]["fraction"] == 1.0
    assert done["progress"]["steps"] > 0 and done["spec"]["dx"] == 0.002 and done["finished"] >= done["started"]

    nc = service.get(f"/runs/{run['id']}/trajectory.nc")
    assert nc.status_code == 200 and nc.headers["content-type"] == "application/x-netcdf"
    ds = open_bytes(nc.content, tmp_path)
    assert ds.sizes["particle"] == 232 and ds.attrs["status"] == "succeeded"

    frame = service.get(f"/runs/{run['id']}/frames/-1", params={"variables": "x,y,density"}).json()
    assert set(frame["variables"]) == {"x", "y", "density"} and len(frame["variables"]["x"]) == 232
    assert frame["index"] == ds.sizes["time"] - 1 and frame["units"]["density"] == "kg m-3"
    assert frame["time"] == pytest.approx(0.05)
    assert service.get(f"/runs/{run['id']}/frames/999").status_code == 404
    bad = service.get(f"/runs/{run['id']}/frames/0", params={"variables": "x,temperature"})
    assert bad.status_code == 422 and "temperature" in bad.text

    diag = service.get(f"/runs/{run['id']}/diagnostics").json()
    assert len(diag["time"]) == ds.sizes["time"] and diag["dt_limit"][1] == "sound"
    assert sum(diag["steps_limited_by"].values()) == done["progress"]["steps"]

    png = service.get(f"/runs/{run['id']}/preview.png", params={"field": "pressure"})
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_full_scenario_body(service):
    spec = service.get("/scenes").json()["couette"]["spec"]
    spec["t_end"] = 0.01
    r = service.post("/runs", json=spec)
    assert r.status_code == 202, r.text
    assert service.get(r.headers["location"]).json()["spec"]["t_end"] == 0.01


@pytest.mark.parametrize("body,field", [
    ({"scene": "hydrostatic", "overrides": {"dx": -1}}, "dx"),
    ({"scene": "hydrostatic", "overrides": {"numerics.cfl": 3}}, "cfl"),
    ({"scene": "nope"}, "scene"),
    ({"scene": "hydrostatic", "overrides": {"no_such_keyword": 1}}, "no_such_keyword"),
    ({"scene": "hydrostatic", "overrides": {"h_over_dx": 10**400}}, "overrides"),
    # a mesh path would have the service read its own disk for a client
    ({"scene": "melting", "overrides": {"shape": "mesh", "mesh": "/etc/passwd", "dim": 3}}, "mesh"),
])
def test_invalid_scene_requests_name_the_field(service, body, field):
    r = service.post("/runs", json=body)
    assert r.status_code == 422, r.text
    assert any(field in [str(p) for p in e["loc"]] for e in r.json()["detail"]), r.json()
    assert service.get("/runs").json()["total"] == 0  # nothing stored


def test_invalid_full_spec_names_the_field(service):
    spec = service.get("/scenes").json()["couette"]["spec"]
    spec["material"]["rho0"] = -5
    r = service.post("/runs", json=spec)
    assert r.status_code == 422
    locs = [e["loc"] for e in r.json()["detail"]]
    assert any(loc[-2:] == ["material", "rho0"] for loc in locs), locs


def test_limits_answer_4xx(service):
    too_many = {"scene": "hydrostatic", "overrides": {"dx": 0.0002}}
    r = service.post("/runs", json=too_many)
    assert r.status_code == 422 and "at most 5,000" in r.text and r.json()["detail"][0]["loc"][-1] == "dx"
    steps = {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "max_steps": 2_000_000}}
    r = service.post("/runs", json=steps)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "numerics", "max_steps"]
    r = service.post("/runs", json=TINY, params={"max_wall_time_s": 3600})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "max_wall_time_s"]
    # an unset step budget is lowered to the cap instead
    r = service.post("/runs", json=TINY)
    assert r.status_code == 202 and service.get(r.headers["location"]).json()["spec"]["numerics"]["max_steps"] == 1_000_000
    for _ in range(4):
        assert service.post("/runs", json=TINY).status_code == 202
    full = service.post("/runs", json=TINY)
    assert full.status_code == 429 and full.headers["retry-after"] == "10"
    big = service.post("/runs", content=json.dumps({"scene": "hydrostatic", "overrides": {"name": "x" * 30_000}}),
                       headers={"content-type": "application/json"})
    assert big.status_code == 413

    def chunks():  # no Content-Length: the size is counted as the body streams in
        yield b'{"scene": "hydrostatic", "overrides": {"name": "'
        for _ in range(30):
            yield b"x" * 1000
        yield b'"}}'

    chunked = service.post("/runs", content=chunks(), headers={"content-type": "application/json"})
    assert chunked.status_code == 413


def test_list_filter_paginate(service):
    ids = [service.post("/runs", json=TINY).json()["id"] for _ in range(3)]
    service.post(f"/runs/{ids[0]}/cancel")
    page = service.get("/runs", params={"limit": 2}).json()
    assert page["total"] == 3 and [r["id"] for r in page["runs"]] == ids[::-1][:2]
    assert [r["id"] for r in service.get("/runs", params={"limit": 2, "offset": 2}).json()["runs"]] == [ids[0]]
    cancelled = service.get("/runs", params={"status": "cancelled"}).json()
    assert cancelled["total"] == 1 and cancelled["runs"][0]["id"] == ids[0]
    assert service.get("/runs", params={"status": "nonsense"}).status_code == 422


def test_cancel_queued_run_never_starts(service):
    run_id = service.post("/runs", json=TINY).json()["id"]
    r = service.delete(f"/runs/{run_id}")
    assert r.status_code == 202 and r.json()["status"] == "cancelled"
    run_queued(service)
    record = service.get(f"/runs/{run_id}").json()
    assert record["status"] == "cancelled" and record["started"] is None
    assert service.post(f"/runs/{run_id}/cancel").status_code == 409


def test_run_ids_cannot_reach_outside_runs(service):
    assert service.get("/runs/0123456789abcdef0123456789abcdef").status_code == 404
    for bad in ("..%2F..%2Fetc%2Fpasswd", "..", "ABCDEF0123456789abcdef0123456789", "x" * 32):
        assert service.get(f"/runs/{bad}/trajectory.nc").status_code in (404, 422)
    with pytest.raises(KeyError):
        service.store.folder("../runs.sqlite")


def test_bearer_token_guards_state_changes(tmp_path):
    settings = Settings(runs_dir=tmp_path / "runs", workers=0, token="s3cret")
    with TestClient(create_app(settings, start_workers=False)) as client:
        assert client.get("/health").status_code == 200  # reads stay open
        r = client.post("/runs", json=TINY)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert client.post("/runs", json=TINY, headers={"Authorization": "Bearer wrong"}).status_code == 401
        ok = client.post("/runs", json=TINY, headers={"Authorization": "Bearer s3cret"})
        assert ok.status_code == 202
        assert client.delete(f"/runs/{ok.json()['id']}").status_code == 401


def test_sweep_runs_every_point_and_combines(service, tmp_path):
    grid = {"dx": [0.002, 0.004], "numerics.cfl": [0.1, 0.05]}
    r = service.post("/sweeps", json={"base": TINY, "grid": grid})
    assert r.status_code == 202, r.text
    sweep = r.json()
    assert sweep["points"] == 4 and sweep["status_counts"] == {"queued": 4}
    # before anything ran: a summary of NaN, not an error
    early = open_bytes(service.get(sweep["summary"]).content, tmp_path, "early.nc")
    assert early.steps.isnull().all()
    run_queued(service)
    assert service.get(f"/sweeps/{sweep['id']}").json()["status_counts"] == {"succeeded": 4}
    ds = open_bytes(service.get(sweep["summary"]).content, tmp_path)
    assert dict(ds.sizes) == {"dx": 2, "numerics.cfl": 2}
    # halving the CFL factor doubles the (sound-limited) steps; coarser dx has fewer particles
    steps = ds.steps.sel(dx=0.002).values
    assert steps[1] == pytest.approx(2 * steps[0], rel=0.02)
    assert ds.particles.sel(dx=0.004).values[0] < ds.particles.sel(dx=0.002).values[0]
    bad = service.post("/sweeps", json={"base": TINY, "grid": {"dx": [0.002, -1.0]}})
    assert bad.status_code == 422 and "point 1" in json.dumps(bad.json())
    # the point count is refused before any point is built
    huge = {"base": TINY, "grid": {k: list(range(1000)) for k in ("a", "b", "c")}}
    r = service.post("/sweeps", json=huge)
    assert r.status_code == 422 and "1,000,000,000 points" in r.text
