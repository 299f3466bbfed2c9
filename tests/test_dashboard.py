"""The dashboard pages: rendered in-process (TestClient), and used in a real headless Chromium
against `sphflow serve` with a real worker on loopback (Playwright drives Debian's chromium).

The browser tests need /usr/bin/chromium (``apt-get install chromium``; .ci/run installs it)
and the ``playwright`` package (test extra; its own browser downloads are never used). Without
them they skip, except under CI (the ``CI`` variable set), where they fail instead.
Screenshots go to ``test-artifacts/`` at the repository root (git-ignored).
"""

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

import sphflow
from api.app import create_app
from api.routes.dashboard import scene_fields
from api.settings import Settings
from api.worker import execute
from sphflow import scenes as scene_module

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
CHROMIUM = os.environ.get("SPHFLOW_CHROMIUM", "/usr/bin/chromium")
# WebGL from SwiftShader (software), for the 3D point view; without it the page draws on a 2D canvas
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TINY = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.01}}


# --- the pages in-process ---------------------------------------------------------------------

@pytest.fixture
def service(tmp_path):
    settings = Settings(runs_dir=tmp_path / "runs", workers=0)
    app = create_app(settings, start_workers=False)
    with TestClient(app) as client:
        client.store, client.settings = app.state.store, settings
        yield client


def run_queued(client):
    while (record := client.store.claim("local:test:0")) is not None:
        execute(client.store, record, client.settings)


def test_pages_render_runs_and_escape_names(service):
    assert service.get("/", follow_redirects=False).headers["location"] == "/dashboard/"
    empty = service.get("/dashboard/")
    assert empty.status_code == 200 and "No runs yet" in empty.text
    body = {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "name": "<script>alert(1)</script>"}}
    run_id = service.post("/runs", json=body).json()["id"]
    page = service.get(f"/dashboard/runs/{run_id}")
    assert page.status_code == 200 and "waiting for a worker" in page.text
    assert "<script>alert" not in page.text and "&lt;script&gt;alert(1)&lt;/script&gt;" in page.text
    assert "The frames appear here as the run writes them" in page.text and "diagnostics.png" not in page.text
    assert service.get(f"/dashboard/runs/{run_id}/diagnostics.png").status_code == 404

    run_queued(service)
    listing = service.get("/dashboard/?partial=true")
    # the live part alone, polled slowly once nothing goes
    assert listing.text.lstrip().startswith('<div data-poll="5000">') and "<html" not in listing.text
    row = re.search(rf'<tr id="run-{run_id}".*?</tr>', listing.text, re.S).group(0)
    assert "succeeded" in row and 'data-fraction="1.0000"' in row and "100 %" in row
    done = service.get(f"/dashboard/runs/{run_id}").text
    assert 'data-poll="0"' in done and "Cancel run" not in done  # a finished run is not refreshed
    assert f'id="pictures" data-run="{run_id}" data-dim="2"' in done
    for link in ("trajectory.nc", "diagnostics", "frames/-1"):
        assert f'href="/runs/{run_id}/{link}"' in done
    png = service.get(f"/dashboard/runs/{run_id}/diagnostics.png")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
    # what the page draws from: the diagnostics (only the frames after since) and the fields written
    full = service.get(f"/runs/{run_id}/diagnostics").json()
    part = service.get(f"/runs/{run_id}/diagnostics", params={"since": full["frames"] - 2}).json()
    assert part["start"] == full["frames"] - 2 and part["time"] == full["time"][-2:] and part["frames"] == full["frames"]
    assert "temperature" not in full["variables"] and {"x", "y", "vx", "vy", "pressure"} <= set(full["variables"])
    missing = service.get("/dashboard/runs/0123456789abcdef0123456789abcdef")
    assert missing.status_code == 404 and missing.headers["content-type"].startswith("text/html")
    assert "Not found" in missing.text and "no run 0123456789abcdef0123456789abcdef" in missing.text
    bad = service.get("/dashboard/?limit=0")
    assert bad.status_code == 422 and "text/html" in bad.headers["content-type"] and "limit" in bad.text
    assert service.get("/runs/0123456789abcdef0123456789abcdef").headers["content-type"] == "application/json"
    assert service.get("/dashboard/static/dashboard.js").headers["content-type"].startswith("text/javascript")
    assert service.get("/dashboard/static/vendor/uPlot.iife.min.js").status_code == 200
    assert service.get("/dashboard/static/..%2Fapp.py").status_code == 404
    assert service.get("/dashboard/static/vendor/..%2F..%2Fapp.py").status_code == 404
    # the pages stay out of the OpenAPI document (the JSON API is the programs' interface)
    assert not [p for p in service.get("/openapi.json").json()["paths"] if p.startswith("/dashboard")]


def test_sweep_page_lists_points_with_their_values(service):
    sweep = service.post("/sweeps", json={"base": TINY, "grid": {"dx": [0.002, 0.004]}}).json()
    page = service.get(f"/dashboard/sweeps/{sweep['id']}").text
    assert "2 points" in page and "2 queued" in page and f"/sweeps/{sweep['id']}/summary.nc" in page
    assert all(f"/dashboard/runs/{r}" in page for r in sweep["runs"])
    assert re.search(r"<td class=\"num\">0.004</td>", page)
    run_queued(service)
    assert "2 succeeded" in service.get(f"/dashboard/sweeps/{sweep['id']}?partial=true").text
    listing = service.get("/dashboard/").text
    assert f'href="/dashboard/sweeps/{sweep["id"]}"' in listing
    assert service.get("/dashboard/sweeps/0123456789abcdef0123456789abcdef").status_code == 404


def test_form_fields_of_every_scene():
    for name in scene_module.SCENES:
        fields = {f["key"]: f for f in scene_fields(name)}
        assert {"dx", "name", "t_end", "output_interval"} <= set(fields), name
        assert fields["dim"]["kind"] == "choice" and fields["dim"]["options"] == ["2", "3"]
        assert fields["dx"]["kind"] == "number" and fields.get("rheology", {"kind": "json"})["kind"] == "json"
    melting = {f["key"]: f for f in scene_fields("melting")}
    assert melting["heat"]["kind"] == "bool" and melting["shape"]["default"] == '"box"'
    assert {f["key"]: f for f in scene_fields("poiseuille")}["columns"]["kind"] == "integer"


def test_token_field_only_when_the_service_has_a_token(tmp_path):
    with TestClient(create_app(Settings(runs_dir=tmp_path / "a", token="s3cret"), start_workers=False)) as c:
        assert 'id="token"' in c.get("/dashboard/submit").text
    with TestClient(create_app(Settings(runs_dir=tmp_path / "b"), start_workers=False)) as c:
        page = c.get("/dashboard/submit?scene=dam_break").text
        assert 'id="token"' not in page and 'data-key="column_width"' in page
        assert c.get("/dashboard/submit?scene=nope").status_code == 200  # falls back to the first form


# --- the pages in a real browser ---------------------------------------------------------------

def _browser_missing() -> str | None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install -e '.[test]')"
    if not (os.path.exists(CHROMIUM) or shutil.which(CHROMIUM)):
        return f"no Chromium at {CHROMIUM} (apt-get install chromium)"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def live_service(tmp_path_factory):
    """`sphflow serve` with one real worker on a loopback port, progress recorded every 0.2 s."""
    missing = _browser_missing()
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"the browser tests must run in CI: {missing}")
        pytest.skip(missing)
    # compile (or load) the engine here, so the worker starts from the disk cache
    sphflow.run(sphflow.scenes.hydrostatic(depth=0.02, width=0.02, dx=0.002, t_end=0.002))
    port = _free_port()
    env = {**os.environ, "SPHFLOW_HEARTBEAT_S": "0.2", "SPHFLOW_THREADS_PER_WORKER": "1"}
    ARTIFACTS.mkdir(exist_ok=True)
    log = open(ARTIFACTS / "dashboard-service.log", "w")  # the service's own output, kept for a failure
    proc = subprocess.Popen([sys.executable, "-m", "sphflow.cli", "serve", "--host", "127.0.0.1", "--port",
                             str(port), "--runs-dir", str(tmp_path_factory.mktemp("dash") / "runs"),
                             "--workers", "1"], env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    client = httpx.Client(base_url=url, timeout=30)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if client.get("/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("the service did not answer within 60 s")
            time.sleep(0.2)
        yield client
    finally:
        client.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(60)
        log.close()


@pytest.fixture(scope="module")
def browser(live_service):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture
def page(browser, live_service):
    context = browser.new_context(base_url=str(live_service.base_url).rstrip("/"),
                                  viewport={"width": 1280, "height": 900})
    context.set_default_timeout(60_000)
    tab = context.new_page()
    errors = []
    tab.on("pageerror", lambda err: errors.append(str(err)))
    yield tab
    context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def shot(page, name: str) -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / name
    page.screenshot(path=str(path), full_page=True)
    return path


def progress_of(tab, selector: str) -> tuple[str, float] | None:
    """(status, fraction) that a page shows in its progress element, None while it has none."""
    got = tab.evaluate("""sel => { const e = document.querySelector(sel);
                                   return e ? [e.dataset.status, Number(e.dataset.fraction)] : null; }""", selector)
    return tuple(got) if got else None


def test_form_shows_validation_errors_next_to_their_fields(page, live_service):
    before = live_service.get("/runs").json()["total"]
    page.goto("/dashboard/submit")
    page.fill("#o-depth", "0.02")
    page.fill("#o-dx", "-1")
    page.click("#submit")
    dx_error = page.locator('[data-error-for="dx"]')
    dx_error.filter(has_text="greater than 0").wait_for()
    # next to its field: the message sits in the field's own row, and the input is marked
    assert page.evaluate("""() => document.querySelector('[data-error-for="dx"]').parentElement
                                  .contains(document.getElementById('o-dx'))""")
    assert page.get_attribute("#o-dx", "aria-invalid") == "true"
    assert page.locator('[data-error-for="depth"]').inner_text() == ""
    shot(page, "dashboard-form-errors.png")
    assert page.url.endswith("/dashboard/submit")
    # a dotted spec path typed in the free text: its message goes under that box
    page.fill("#o-dx", "")
    page.fill("#extra", "numerics.cfl = 3")
    page.click("#submit")
    extra_error = page.locator('[data-error-for="extra"]')
    extra_error.filter(has_text="numerics.cfl").wait_for()
    assert "0.5" in extra_error.inner_text() and dx_error.inner_text() == ""  # the earlier message cleared
    assert page.get_attribute("#o-dx", "aria-invalid") is None
    # a service limit (particles) lands next to dx too
    page.fill("#o-dx", "0.00001")
    page.fill("#extra", "")
    page.click("#submit")
    dx_error.filter(has_text="at most 250,000").wait_for()
    assert extra_error.inner_text() == ""
    assert live_service.get("/runs").json()["total"] == before  # nothing was queued
    # another scene: the form is rebuilt with its keywords
    page.select_option("#scene", "dam_break")
    page.wait_for_url("**/dashboard/submit?scene=dam_break")
    assert page.locator("#o-column_width").get_attribute("placeholder") == "0.05715"


def test_submit_from_the_form_watch_progress_open_the_finished_run(page, live_service):
    (ARTIFACTS / "dashboard-runs-live.png").unlink(missing_ok=True)
    # a run of a few seconds: long enough to be seen between 0 and 1 at 0.2 s heartbeats
    page.goto("/dashboard/submit")
    for key, value in {"depth": "0.02", "width": "0.02", "dx": "0.002", "t_end": "1.5",
                       "output_interval": "0.1", "name": "dashboard-test"}.items():
        page.fill(f"#o-{key}", value)
    page.click("#submit")
    page.wait_for_url(re.compile(r".*/dashboard/runs/[0-9a-f]{32}$"))
    run_id = page.url.rsplit("/", 1)[1]
    # the runs list in a second tab, refreshing by itself as well
    listing = page.context.new_page()
    listing.goto("/dashboard/")
    seen, listed = [], []
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        now = progress_of(page, "#run-progress .progress")
        row = progress_of(listing, f"#run-{run_id} .progress")
        if now and (not seen or seen[-1] != now):
            seen.append(now)
        if row and (not listed or listed[-1] != row):
            listed.append(row)
            if row[0] == "running" and 0 < row[1] < 1 and not (ARTIFACTS / "dashboard-runs-live.png").exists():
                shot(listing, "dashboard-runs-live.png")
        if now and now[0] in ("succeeded", "failed", "cancelled") and row and row[0] == now[0]:
            break
        time.sleep(0.1)
    assert seen and seen[-1] == ("succeeded", 1.0), (seen, live_service.get(f"/runs/{run_id}").json())
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions), seen
    # the bar moved on the page, without a reload: seen running part-way before it finished
    assert any(s == "running" and 0 < f < 1 for s, f in seen), seen
    assert listed[-1] == ("succeeded", 1.0) and any(s != "succeeded" for s, _ in listed), listed
    listing.close()

    # the finished run's page: its frame and plots drawn, its downloads served
    page.reload()
    page.wait_for_function(SHOWN_BOTH)
    assert page.get_attribute("#preview", "data-frame") == "15"  # the last frame, t = 1.5
    text = page.inner_text("#live")
    record = live_service.get(f"/runs/{run_id}").json()
    assert record["progress"]["frames"] == 16  # t = 0, 0.1, ..., 1.5
    assert "100 %" in text and f"{record['progress']['steps']} steps" in text and "16 frames" in text
    # the field menu offers what this isothermal Newtonian run wrote, and only that
    offered = page.eval_on_selector_all("#field option", "os => os.map(o => o.textContent)")
    assert offered[0] == "speed" and "pressure" in offered and "temperature" not in offered and "yielded" not in offered
    href = page.get_attribute("#download-trajectory", "href")
    nc = page.request.get(href)
    assert nc.ok and nc.headers["content-type"] == "application/x-netcdf" and nc.body()[:4] == b"CDF\x05"  # streamed as CDF-5 (api.routes.results)
    path = shot(page, "dashboard-run.png")
    assert path.stat().st_size > 20_000
    # another colour field: the frame is redrawn by it; the scrubber goes back to frame 3
    page.select_option("#field", "pressure")
    page.wait_for_function("() => document.getElementById('preview').dataset.field === 'pressure'")
    page.fill("#frame", "3")
    page.dispatch_event("#frame", "input")
    page.wait_for_function("() => document.getElementById('preview').dataset.frame === '3'")
    assert "frame 3 of 15" in page.inner_text("#frame-label")


def test_sweep_page_follows_its_points(page, live_service):
    body = {"base": TINY, "grid": {"dx": [0.002, 0.004]}}
    sweep = live_service.post("/sweeps", json=body).json()
    page.goto(f"/dashboard/sweeps/{sweep['id']}")
    page.locator("#sweep-counts").filter(has_text="2 succeeded").wait_for(timeout=180_000)
    rows = page.locator("#sweep-points tbody tr")
    assert rows.count() == 2
    assert [rows.nth(i).locator("td").nth(1).inner_text() for i in range(2)] == ["0.002", "0.004"]
    summary = page.request.get(page.get_attribute("#download-summary", "href"))
    assert summary.ok and summary.body()[:4] == b"\x89HDF"
    shot(page, "dashboard-sweep.png")
    rows.nth(1).locator("a").click()
    page.wait_for_url(f"**/dashboard/runs/{sweep['runs'][1]}")
    assert page.inner_text("#run-status") == "succeeded"


def test_cancel_button_stops_a_running_run(page, live_service):
    long = {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "t_end": 200.0, "output_interval": 0.05}}
    run_id = live_service.post("/runs", json=long).json()["id"]
    page.goto(f"/dashboard/runs/{run_id}")
    page.locator("#run-status").filter(has_text="running").wait_for(timeout=120_000)
    page.click("button.cancel")
    page.locator("#run-status").filter(has_text="cancelled").wait_for(timeout=60_000)
    record = live_service.get(f"/runs/{run_id}").json()
    assert record["status"] == "cancelled" and record["progress"]["sim_time_s"] < 200.0
    assert page.locator("button.cancel").count() == 0  # a run that has ended offers no cancel


SHOWN_BOTH = """() => ['preview', 'diagnostics'].every(id => {
  const e = document.getElementById(id); return e && e.dataset.drawn === 'true'; })"""
SAMPLER = """() => {
  const shown = sel => { const e = document.querySelector(sel);
                         if (!e) return false;
                         if (e.tagName === 'IMG') return e.complete && e.naturalWidth > 0;
                         return e.dataset.drawn === 'true'; };
  window.__samples = [];
  window.__sampler = setInterval(() => {
    const s = document.getElementById('run-status');
    window.__samples.push([s ? s.textContent.trim() : '', shown('#preview') && shown('#diagnostics')]);
  }, 25);
}"""


def test_live_pictures_appear_while_the_run_goes(page, live_service):
    """Issue 36, item 1: while a run goes, both pictures are drawn, and once drawn never go blank
    again (a new frame replaces the picture only once it is ready); sampled every 25 ms in the page."""
    # 4-10 s of stepping on one thread: several batches of frames while the page watches
    body = {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "t_end": 4.0, "output_interval": 0.05,
                                                  "name": "live-pictures"}}
    run_id = live_service.post("/runs", json=body).json()["id"]
    page.goto(f"/dashboard/runs/{run_id}")
    page.evaluate(SAMPLER)
    page.wait_for_function("() => { const s = document.getElementById('run-status'); "
                           "return s && s.textContent.trim() !== 'queued'; }", timeout=240_000)
    if page.inner_text("#run-status") == "running":  # mid-run, both drawn: the picture of the page people watch
        try:
            page.wait_for_function(f"() => document.getElementById('run-status').textContent.trim() !== 'running' "
                                   f"|| ({SHOWN_BOTH})()", timeout=60_000)
        finally:
            if page.inner_text("#run-status") == "running":
                shot(page, "dashboard-run-live.png")
    page.locator("#run-status").filter(has_text=re.compile("succeeded|failed|cancelled")).wait_for(timeout=240_000)
    samples = page.evaluate("() => { clearInterval(window.__sampler); return window.__samples; }")
    running = [both for status, both in samples if status == "running"]
    assert len(running) > 40, f"the run was seen running for {len(running)} samples only"
    assert any(running), f"while it ran ({len(running)} samples), the pictures were never both drawn"
    first = running.index(True)
    blank = running[first:].count(False)
    record = live_service.get(f"/runs/{run_id}").json()
    assert blank == 0, (f"drawn pictures went blank in {blank} of {len(running) - first} samples while it ran "
                        f"({record['progress']['wall_time_s']:.1f} s, {record['progress']['frames']} frames)")
    page.wait_for_function("() => document.getElementById('preview').dataset.drawn === 'true' || "
                           "document.getElementById('preview').complete")
    shot(page, "dashboard-run-finished-live.png")


def _finished(live_service, body) -> str:
    run_id = live_service.post("/runs", json=body).json()["id"]
    deadline = time.monotonic() + 240
    while live_service.get(f"/runs/{run_id}").json()["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, "the run did not end within 240 s"
        time.sleep(0.2)
    assert live_service.get(f"/runs/{run_id}").json()["status"] == "succeeded"
    return run_id


def test_scrubber_and_turning_point_view_of_a_3d_run(page, live_service):
    body = {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "dim": 3, "dx": 0.004, "t_end": 0.05,
                                                  "output_interval": 0.005, "name": "3d-view"}}
    run_id = _finished(live_service, body)
    page.goto(f"/dashboard/runs/{run_id}")
    page.wait_for_function(SHOWN_BOTH)
    assert page.get_attribute("#pictures", "data-dim") == "3"
    frames = live_service.get(f"/runs/{run_id}").json()["progress"]["frames"]
    assert page.get_attribute("#preview", "data-frame") == str(frames - 1)
    webgl = page.get_attribute("#preview", "data-webgl")
    before = page.locator("#preview canvas").screenshot()
    box = page.locator("#preview canvas").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] / 2 + 120, box["y"] + box["height"] / 2 + 40, steps=8)
    page.mouse.up()
    assert page.locator("#preview canvas").screenshot() != before, "dragging did not turn the view"
    # the scrubber: frame 2, then play to the end
    page.fill("#frame", "2")
    page.dispatch_event("#frame", "input")
    page.wait_for_function("() => document.getElementById('preview').dataset.frame === '2'")
    page.select_option("#field", "density")
    page.wait_for_function("() => document.getElementById('preview').dataset.field === 'density'")
    shot(page, "dashboard-3d-scrubber.png")
    page.click("#play")
    page.wait_for_function(f"() => document.getElementById('preview').dataset.frame === '{frames - 1}'")
    assert webgl in ("true", "false")
    (ARTIFACTS / "dashboard-3d-webgl.txt").write_text(f"webgl={webgl}\n")


def test_runs_list_settings_filters_and_comparison(page, live_service):
    a = _finished(live_service, {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "name": "cmp-a"}})
    b = _finished(live_service, {"scene": "hydrostatic", "overrides": {**TINY["overrides"], "dx": 0.004,
                                                                       "name": "cmp-b"}})
    page.goto("/dashboard/?q=cmp-")
    rows = page.locator("table.runs tbody tr")
    assert rows.count() == 2
    headers = page.eval_on_selector_all("table.runs th.setting", "hs => hs.map(h => h.textContent.trim())")
    assert "dx" in headers, headers
    dx = headers.index("dx")
    values = [rows.nth(i).locator("td.setting").nth(dx).inner_text() for i in range(2)]
    assert values == ["0.004", "0.002"], values  # newest first
    page.select_option("#filter-status", "failed")
    page.click("#filter button[type=submit]")
    page.wait_for_url("**status=failed**")
    assert page.locator("table.runs tbody tr").count() == 0
    page.goto("/dashboard/?q=cmp-")
    assert page.is_disabled("#compare")
    for run_id in (a, b):
        page.check(f"#run-{run_id} input[type=checkbox]")
    assert not page.is_disabled("#compare")
    page.click("#compare")
    page.wait_for_url("**/dashboard/compare?**")
    page.wait_for_function("() => document.getElementById('compare-plots').dataset.drawn === 'true'")
    table = page.inner_text("#spec-difference")
    assert "dx" in table and "0.002" in table and "0.004" in table
    shot(page, "dashboard-compare.png")


def test_sweep_from_the_form_and_its_metric_plot(page, live_service):
    page.goto("/dashboard/submit")
    for key, value in {"depth": "0.02", "width": "0.02", "t_end": "0.02"}.items():
        page.fill(f"#o-{key}", value)
    page.fill("#grid", "dx = 0.002, 0.003, 0.004\nrho0 = 1000, 1200")
    assert "6 runs" in page.inner_text("#grid-count")
    page.click("#submit")
    page.wait_for_url(re.compile(r".*/dashboard/sweeps/[0-9a-f]{32}$"))
    page.locator("#sweep-counts").filter(has_text="6 succeeded").wait_for(timeout=240_000)
    page.wait_for_function("() => document.getElementById('sweep-chart').dataset.drawn === 'true' && "
                           "document.getElementById('sweep-note').textContent.startsWith('6 of 6')", timeout=60_000)
    page.select_option("#sweep-metric", "steps")
    page.wait_for_function("() => document.querySelector('#sweep-chart .u-title').textContent === 'steps over dx'")
    legend = page.inner_text("#sweep-chart")
    assert "rho0 = 1000" in legend and "rho0 = 1200" in legend
    shot(page, "dashboard-sweep-plot.png")


def test_sign_in_from_the_browser_under_token_reads(browser, tmp_path):
    """--token-reads: the pages send a person to the sign-in form; the cookie it sets opens them."""
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "sphflow.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
                             "--runs-dir", str(tmp_path / "runs"), "--workers", "0", "--token", "s3cret",
                             "--token-reads"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(url + "/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline and proc.poll() is None, "the service did not answer within 60 s"
            time.sleep(0.2)
        context = browser.new_context(base_url=url)
        tab = context.new_page()
        tab.goto("/dashboard/submit")
        assert "/dashboard/signin?next=" in tab.url
        tab.fill("#signin-token", "wrong")
        tab.click("#signin")
        assert "not the token of this service" in tab.inner_text("#signin-error")
        tab.fill("#signin-token", "s3cret")
        tab.click("#signin")
        tab.wait_for_url("**/dashboard/submit")
        assert tab.locator("#submit-form").count() == 1 and tab.locator("#token").count() == 0  # signed in
        cookie = next(c for c in context.cookies() if c["name"] == "sphflow_token")
        assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
        assert tab.evaluate("() => document.cookie") == ""  # no script reads it
        assert tab.request.get("/runs").status == 200  # the JSON reads too
        shot(tab, "dashboard-signed-in.png")
        context.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
