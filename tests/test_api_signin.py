"""A person signs in to a service with --token-reads: a form sets an HttpOnly cookie that is checked
as the header is (issue 36, item 4). In-process."""

import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from api.settings import Settings

TINY = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.01}}
HTML = {"accept": "text/html,application/xhtml+xml"}
DASHBOARD = {"x-requested-with": "sphflow-dashboard"}


@pytest.fixture
def locked(tmp_path):
    settings = Settings(runs_dir=tmp_path / "runs", workers=0, token="s3cret", token_reads=True)
    with TestClient(create_app(settings, start_workers=False), base_url="http://127.0.0.1") as client:
        yield client


def test_a_browser_is_sent_to_the_sign_in_form_not_a_401_json(locked):
    r = locked.get("/dashboard/runs/0123456789abcdef0123456789abcdef?field=speed", headers=HTML,
                   follow_redirects=False)
    assert r.status_code == 303, r.text
    assert r.headers["location"].startswith("/dashboard/signin?next=")
    form = locked.get(r.headers["location"], headers=HTML)
    assert form.status_code == 200 and "text/html" in form.headers["content-type"]
    assert 'type="password"' in form.text and 'name="token"' in form.text
    assert locked.get("/dashboard/static/dashboard.css").status_code == 200  # the form's own style
    assert locked.get("/runs").status_code == 401  # a program still gets the JSON 401


def test_the_form_sets_an_httponly_cookie_checked_as_the_header_is(locked):
    wrong = locked.post("/dashboard/signin", data={"token": "nope", "next": "/dashboard/"}, follow_redirects=False)
    assert wrong.status_code == 401 and "not the token of this service" in wrong.text and "set-cookie" not in wrong.headers
    r = locked.post("/dashboard/signin", data={"token": "s3cret", "next": "/dashboard/submit"}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/dashboard/submit"
    cookie = r.headers["set-cookie"]
    assert "sphflow_token=" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
    # the cookie opens the pages and the reads, as the header does
    assert locked.get("/dashboard/").status_code == 200
    assert locked.get("/runs").status_code == 200
    # a write with the cookie needs the dashboard's own header (no cross-site form can send it)
    assert locked.post("/runs", json=TINY).status_code == 401
    assert locked.post("/runs", json=TINY, headers=DASHBOARD).status_code == 202
    # a forged cookie is no token
    locked.cookies.set("sphflow_token", "s3cre7")
    assert locked.get("/runs").status_code == 401
    # signing out forgets it
    locked.cookies.set("sphflow_token", "s3cret")
    out = locked.post("/dashboard/signout", headers=DASHBOARD, follow_redirects=False)
    assert out.status_code == 303 and "sphflow_token=" in out.headers["set-cookie"]
    locked.cookies.clear()
    assert locked.get("/runs").status_code == 401


def test_next_never_leaves_the_service(locked):
    for target in ("https://evil.example/", "//evil.example/", "/\\evil.example"):
        r = locked.post("/dashboard/signin", data={"token": "s3cret", "next": target}, follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/dashboard/", target
