"""Refusals that name the field the request wrote, the token before the body size, and an OpenAPI
document that tells the truth about auth, the 400 and cancel (issue 36, item 5). In-process."""

import json

import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from api.settings import Settings

AUTH = {"Authorization": "Bearer s3cret"}
JSON = {"content-type": "application/json"}


@pytest.fixture
def service(tmp_path):
    with TestClient(create_app(Settings(runs_dir=tmp_path / "runs", workers=0), start_workers=False)) as client:
        yield client


def post_raw(client, raw: str, url: str = "/runs", headers=None):
    return client.post(url, content=raw, headers={**JSON, **(headers or {})})


def locs(r) -> list[list]:
    return [e["loc"] for e in r.json()["detail"]]


def test_nan_override_is_named_as_no_number(service):
    r = post_raw(service, '{"scene": "dam_break", "overrides": {"t_end": NaN}}')
    assert r.status_code == 422 and locs(r) == [["body", "overrides", "t_end"]], r.text
    msg = r.json()["detail"][0]["msg"]
    assert "NaN" in msg and "less than" not in msg, msg
    r = post_raw(service, '{"scene": "dam_break", "overrides": {"rheology": {"model": "bingham", "tau0": Infinity}}}')
    assert r.status_code == 422 and locs(r) == [["body", "overrides", "rheology", "tau0"]], r.text
    r = post_raw(service, '{"base": {"scene": "dam_break"}, "grid": {"t_end": [0.1, NaN]}}', "/sweeps")
    assert r.status_code == 422 and locs(r) == [["body", "grid", "t_end", 1]], r.text


def test_a_tiny_dx_is_blamed_on_dx(service):
    r = service.post("/runs", json={"scene": "dam_break", "overrides": {"dx": 1e-300}})
    assert r.status_code == 422, r.text
    assert locs(r) == [["body", "overrides", "dx"]], r.text
    assert "dx" in r.json()["detail"][0]["msg"]


def test_unknown_top_level_key_is_named_where_it_was_written(service):
    r = service.post("/runs", json={"scene": "dam_break", "evil": 1})
    assert r.status_code == 422 and locs(r) == [["body", "evil"]], r.text
    spec = service.get("/scenes").json()["couette"]["spec"]
    r = service.post("/runs", json={**spec, "evil": 1})
    assert r.status_code == 422 and ["body", "evil"] in locs(r), r.text
    r = service.post("/sweeps", json={"base": {"scene": "dam_break", "evil": 1}, "grid": {"dx": [0.01]}})
    assert r.status_code == 422 and locs(r) == [["body", "base", "evil"]], r.text


def test_unknown_scene_keyword_suggests_a_close_name_not_every_name(service):
    r = service.post("/runs", json={"scene": "dam_break", "overrides": {"colum_width": 0.1}})
    assert r.status_code == 422 and locs(r) == [["body", "overrides", "colum_width"]]
    msg = r.json()["detail"][0]["msg"]
    assert "column_width" in msg and msg.count(",") < 10, msg


def test_malformed_json_is_a_400_naming_the_position(service):
    r = post_raw(service, '{"scene": "dam_break", "overrides": {"t_end": 0.1}')
    assert r.status_code == 400, r.text
    assert r.json()["code"] == "request.json" and "position" in r.json()["detail"]
    assert post_raw(service, "{", "/sweeps").status_code == 400


def test_a_big_body_without_the_token_gets_401_not_413(tmp_path):
    settings = Settings(runs_dir=tmp_path / "runs", workers=0, token="s3cret")
    with TestClient(create_app(settings, start_workers=False)) as client:
        big = b" " * 5_000_000
        assert client.post("/runs", content=big, headers=JSON).status_code == 401
        r = client.post("/runs", content=big, headers={**JSON, **AUTH})
        assert r.status_code == 413 and r.json()["code"] == "limit.body", r.text


def _operations(doc):
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            yield path, method, op


def test_openapi_tells_the_truth_about_auth_400_and_cancel(tmp_path):
    def doc(**kw):
        with TestClient(create_app(Settings(runs_dir=tmp_path / str(len(kw)), workers=0, **kw),
                                   start_workers=False)) as c:
            return c.get("/openapi.json").json()

    open_doc = doc()
    assert not [(p, m) for p, m, op in _operations(open_doc) if op.get("security")], "no token: no auth asked"
    assert "securitySchemes" not in open_doc.get("components", {})
    assert not any("401" in op["responses"] for _, _, op in _operations(open_doc))
    for path in ("/runs", "/sweeps"):
        assert "400" in open_doc["paths"][path]["post"]["responses"], path
    delete = open_doc["paths"]["/runs/{run_id}"]["delete"]
    assert "cancel" in delete["summary"].lower() and "delete" not in delete["summary"].lower()
    assert "not delete" in delete["description"].lower()

    writes = doc(token="s3cret")
    secured = {(p, m) for p, m, op in _operations(writes) if op.get("security")}
    assert ("/runs", "post") in secured and ("/runs/{run_id}", "delete") in secured
    assert ("/runs", "get") not in secured and ("/health", "get") not in secured

    reads = doc(token="s3cret", token_reads=True)
    secured = {(p, m) for p, m, op in _operations(reads) if op.get("security")}
    assert ("/runs", "get") in secured and ("/runs/{run_id}/frames/{k}", "get") in secured
    assert ("/health", "get") not in secured
    assert all("401" in reads["paths"][p][m]["responses"] for p, m in secured)
    assert json.dumps(reads)  # the document is JSON
