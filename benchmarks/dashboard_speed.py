"""The dashboard's speed in headless Chromium against `sphflow serve` on loopback (issue 36).

    .venv/bin/python benchmarks/dashboard_speed.py [--runs 1000] [--repeat 5]

1. The runs page with ``--runs`` records in the store (specs that differ in dx, t_end and the
   rheology): the server's answer time for ``/dashboard/?limit=1000`` and the browser's time to
   its load event.
2. A running run's page: the time from navigation to the first frame drawn and to the
   diagnostics plotted; then, over ``--watch`` seconds, what the page fetched again (the
   diagnostics from ``since``, each frame once).

Prints one JSON object; nothing is asserted (timings are figures, not tests).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fill_store(runs_dir: Path, count: int) -> None:
    """``count`` finished records (no files): what the runs page reads."""
    from api.store import RunStore
    from sphflow.overrides import from_scene
    from sphflow.run_status import RUNNING, SUCCEEDED

    store = RunStore(runs_dir)
    entries = []
    for i in range(count):
        law = {"model": "bingham", "tau0": 5.0 + i % 7, "plastic_viscosity": 0.1} if i % 3 else None
        s = from_scene("dam_break", {"dx": 0.004 + 0.0005 * (i % 5), "t_end": 0.1 + 0.01 * (i % 4),
                                      **({"rheology": law} if law else {})})
        entries.append(dict(spec_json=s.model_dump_json(), name=s.name, particles=1000 + i, t_end=s.t_end,
                            max_wall_time_s=600.0, est_bytes=0))
    for start in range(0, count, 200):
        records = store.create_runs(entries[start:start + 200])
        with store._connect() as db:
            for r in records:
                db.execute("UPDATE runs SET status = ?, started = created, finished = created + 5, sim_time = t_end, "
                           "steps = 1000, frames = 21, wall_time = 5 WHERE id = ?", (SUCCEEDED, r["id"]))
    assert RUNNING


def serve(runs_dir: Path, workers: int) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {**os.environ, "SPHFLOW_HEARTBEAT_S": "0.2", "SPHFLOW_THREADS_PER_WORKER": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "sphflow.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
                             "--runs-dir", str(runs_dir), "--workers", str(workers)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/health", timeout=2).json()["warm"]:
                return proc, url
        except (httpx.TransportError, ValueError):
            pass
        time.sleep(0.2)
    raise RuntimeError("the service did not warm up within 120 s")


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)


def runs_page(browser, runs: int, repeat: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        fill_store(Path(tmp) / "runs", runs)
        proc, url = serve(Path(tmp) / "runs", 0)
        try:
            server, loads = [], []
            for _ in range(repeat):
                t0 = time.perf_counter()
                r = httpx.get(url + "/dashboard/", params={"limit": 1000}, timeout=60)
                server.append(time.perf_counter() - t0)
                assert r.status_code == 200
            size = len(r.content)
            page = browser.new_page()
            for _ in range(repeat):
                page.goto(url + "/dashboard/?limit=1000", wait_until="load")
                loads.append(page.evaluate("() => performance.getEntriesByType('navigation')[0].loadEventEnd") / 1000)
            rows = page.locator("table.runs tbody tr").count()
            default = []  # the page as it opens: the newest 50 of them
            for _ in range(repeat):
                page.goto(url + "/dashboard/", wait_until="load")
                default.append(page.evaluate("() => performance.getEntriesByType('navigation')[0].loadEventEnd") / 1000)
            columns = page.eval_on_selector_all("table.runs th.setting", "hs => hs.map(h => h.textContent.trim())")
            page.close()
        finally:
            stop(proc)
    return {"runs": runs, "rows_shown": rows, "setting_columns": columns, "html_bytes": size,
            "server_s": {"median": statistics.median(server), "max": max(server)},
            "browser_load_s": {"median": statistics.median(loads), "max": max(loads)},
            "default_page_50_rows_browser_load_s": {"median": statistics.median(default), "max": max(default)},
            "load_average": os.getloadavg()[0]}


def running_page(browser, watch_s: float) -> dict:
    body = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 40.0,
                                                  "output_interval": 0.05}}
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = serve(Path(tmp) / "runs", 1)
        try:
            run_id = httpx.post(url + "/runs", json=body).json()["id"]
            while httpx.get(f"{url}/runs/{run_id}").json()["progress"]["frames"] < 3:
                time.sleep(0.1)
            page = browser.new_page()
            fetched = []

            def seen(r):
                if r.url.startswith(url + "/runs/"):
                    fetched.append((r.url.replace(url, ""), len(r.body() or b"")))

            page.on("response", seen)
            page.goto(f"{url}/dashboard/runs/{run_id}")
            page.wait_for_function("() => document.getElementById('preview').dataset.drawn === 'true'")
            first_frame = page.evaluate("() => performance.now()") / 1000
            page.wait_for_function("() => document.getElementById('diagnostics').dataset.drawn === 'true'")
            first_plot = page.evaluate("() => performance.now()") / 1000
            time.sleep(watch_s)
            frames_shown = int(page.get_attribute("#diagnostics", "data-frames"))
            page.close()
            httpx.post(f"{url}/runs/{run_id}/cancel")
        finally:
            stop(proc)
    diag = [(u, n) for u, n in fetched if "/diagnostics" in u]
    frames = [u.split("?")[0] for u, _ in fetched if "/frames/" in u]
    return {"load_average": os.getloadavg()[0], "first_frame_drawn_s": first_frame, "diagnostics_plotted_s": first_plot, "watched_s": watch_s,
            "frames_in_plot_at_end": frames_shown, "diagnostics_requests": len(diag),
            "diagnostics_bytes_first": diag[0][1] if diag else 0,
            "diagnostics_bytes_later_median": statistics.median([n for _, n in diag[1:]]) if len(diag) > 1 else 0,
            "diagnostics_since_0": sum("since=0" in u for u, _ in diag),
            "frame_requests": len(frames), "frame_requests_repeated": len(frames) - len(set(frames))}


def main() -> None:
    from playwright.sync_api import sync_playwright

    from test_dashboard import CHROMIUM, CHROMIUM_ARGS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--watch", type=float, default=10.0)
    args = ap.parse_args()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            out = {"runs_page": runs_page(browser, args.runs, args.repeat),
                   "running_run_page": running_page(browser, args.watch)}
        finally:
            browser.close()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
