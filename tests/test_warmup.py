"""Compile ahead (sphflow.warmup): `sphflow compile` fills the on-disk cache so that a second
process compiles nothing (numba's own compile events counted), its record of compile times, the
progress bar's words from that record, and the service's workers warming before their first run.

One cold compile in all (the default path, in a fresh NUMBA_CACHE_DIR shared by the module);
every other check reuses it or compiles nothing.
"""

import json
import os
import selectors
import subprocess
import sys
import time

import numba
import numpy as np
import pytest
from fastapi.testclient import TestClient

import sphflow
from api.app import create_app
from api.settings import Settings
from api.store import READY, WARMING
from sphflow import warmup
from sphflow.engine._jit import source_hash
from sphflow.numerics import resolve
from sphflow.runner import Progress, Simulation, _ProgressBar

# a run in a second process, counting numba's compile events around the whole command line
COUNTED = """
import json, sys
from numba.core import event
from sphflow.cli import main
with event.install_recorder("numba:compile") as rec:
    code = main(sys.argv[1:])
print(json.dumps({"code": code, "compiles": sum(e.is_start for _, e in rec.buffer)}))
"""


def _env(cache) -> dict:
    return {**os.environ, "NUMBA_CACHE_DIR": str(cache)}


def _cli(*args, cache, timeout=600):
    return subprocess.run([sys.executable, "-m", "sphflow.cli", *args], capture_output=True, text=True,
                          env=_env(cache), timeout=timeout)


def _record(cache) -> dict:
    return json.loads((cache / f"numba-{source_hash()}" / warmup.RECORD_NAME).read_text())["paths"]


@pytest.fixture(scope="module")
def filled(tmp_path_factory):
    """A fresh cache filled by `sphflow compile --paths dam_break` (a cold compile of the default path)."""
    cache = tmp_path_factory.mktemp("numba-cache")
    t0 = time.monotonic()
    out = _cli("compile", "--paths", "dam_break", cache=cache)
    assert out.returncode == 0, out.stderr[-3000:]
    return cache, out, time.monotonic() - t0


@pytest.mark.extended
def test_compile_then_a_second_process_compiles_nothing(filled, tmp_path):
    cache, out, _ = filled
    assert "dam_break: compiled in" in out.stderr and "1 compiled (dam_break)" in out.stderr
    # README command 1's scene, in a second process: no compile event at all, stepping at once
    run = subprocess.run([sys.executable, "-c", COUNTED, "run", "dam_break", "--set", "t_end=0.002",
                          "-o", str(tmp_path / "dam.nc")], capture_output=True, text=True, env=_env(cache),
                         timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads(run.stdout.splitlines()[-1]) == {"code": 0, "compiles": 0}
    assert "compiling" not in run.stderr and "compiled (" not in run.stderr
    # the path is cached now: a second `sphflow compile` says so, in about a second
    again = _cli("compile", "--paths", "dam_break", cache=cache)
    assert again.returncode == 0 and "dam_break: cached (" in again.stderr, again.stderr[-2000:]


@pytest.mark.extended
def test_the_record_holds_the_measured_compile_time(filled):
    cache, out, wall = filled
    entry = _record(cache)["dam_break"]
    # measured on a cache with nothing in it: the 'alone' figure, within the command's own wall time
    assert 1.0 < entry["alone"] < wall and "after_others" not in entry
    listing = _cli("compile", "--list", cache=cache)
    assert listing.returncode == 0, listing.stderr
    lines = {line.split()[0]: line for line in listing.stdout.splitlines()}
    assert set(lines) == set(warmup.PATHS) and "cached" in lines["dam_break"]
    assert "to compile, about" in lines["isph"]


def test_list_names_every_path_and_refuses_an_unknown_one(tmp_path):
    cache = tmp_path  # refused before anything compiles
    bad = _cli("compile", "--paths", "dam_break,warp_drive", cache=cache)
    assert bad.returncode == 2 and "warp_drive" in bad.stderr and "implicit_wcsph" in bad.stderr


def test_each_path_scene_takes_its_path_and_runs_find_theirs():
    for name, path in warmup.PATHS.items():
        s, _ = resolve(path.scenario())
        assert warmup.path_key(s) == path.key, name
        assert warmup.path_for(s) == name
        assert Simulation(s, start=False).build.name == path.key[4], name  # the build the path names
    scenes = sphflow.scenes
    assert warmup.path_for(resolve(scenes.dam_break())[0]) == "dam_break"
    assert warmup.path_for(resolve(scenes.melting())[0]) == "heat"
    assert warmup.path_for(resolve(scenes.hydrostatic(dim=3, dx=0.04))[0]) == "dam_break_3d"
    assert warmup.path_for(resolve(scenes.dam_break(pressure_solver="isph"))[0]) == "isph"
    if numba.config.NUMBA_NUM_THREADS > 1:  # a run on more than one thread takes the parallel build
        big = resolve(scenes.dam_break(dim=3, dx=0.057 / 10))[0]
        assert big.numerics.threads > 1 and warmup.path_for(big) == "dam_break_3d_parallel"


def _stderr_until(proc, text: str, timeout: float) -> str:
    """What ``proc`` writes to stderr until ``text`` shows (tqdm's lines end in \\r, not \\n)."""
    seen = b""
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stderr, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout
        while text.encode() not in seen and time.monotonic() < deadline and proc.poll() is None:
            if sel.select(timeout=0.5):
                seen += os.read(proc.stderr.fileno(), 65536)
    return seen.decode(errors="replace")


def test_progress_names_the_recorded_seconds_on_a_cold_cache(tmp_path):
    """A cold cache whose record says 123.4 s: the bar says so before it compiles (the process is
    stopped there: the compile itself is not waited for)."""
    cache = tmp_path / "cache"
    folder = cache / f"numba-{source_hash()}"
    folder.mkdir(parents=True)
    (folder / warmup.RECORD_NAME).write_text(json.dumps({"paths": {"dam_break": {"alone": 123.4,
                                                                                  "after_others": 7.0}}}))
    proc = subprocess.Popen([sys.executable, "-m", "sphflow.cli", "run", "dam_break", "--set", "t_end=0.002",
                             "-o", str(tmp_path / "dam.nc")], stderr=subprocess.PIPE, env=_env(cache))
    try:
        seen = _stderr_until(proc, "about 123 s)", timeout=120)
    finally:
        proc.kill()
        proc.wait()
    assert "compiling (first run only, about 123 s)" in seen, seen[-2000:]


def test_progress_bar_words():
    bar = _ProgressBar(1.0)
    try:
        assert bar.bar.postfix == "starting"
        bar.starting(45.2)
        assert bar.bar.postfix == "compiling (first run only, about 45 s)"
        bar(Progress(0.01, 1.0, 20, 46.0, 1, warm=(46.0, 0.01, 20)))
        assert bar.bar.postfix.startswith("compiled (46.0 s), measuring the rate")
        bar.starting(None)  # a warm cache: nothing about compiling
        assert bar.bar.postfix == "starting"
        bar(Progress(0.01, 1.0, 20, 0.9, 1, warm=(0.9, 0.01, 20)))
        assert "compil" not in bar.bar.postfix and "measuring the rate" in bar.bar.postfix
    finally:
        bar.close()


# --- the service ------------------------------------------------------------------------------

@pytest.fixture
def service(tmp_path):
    settings = Settings(runs_dir=tmp_path / "runs", workers=0)
    app = create_app(settings, start_workers=False)
    with TestClient(app) as client:
        client.store = app.state.store
        yield client


def test_status_and_pages_say_what_the_workers_compile(service):
    """The words from the store's records, in-process: a worker warming on a cold cache, a run
    whose worker compiles its path and one whose worker has the code (the reported bug: that one
    said "compiling" too)."""
    store = service.store
    assert service.get("/health").json()["warm"] is True
    store.set_worker("local:elsewhere:1", WARMING, compile_s=47.6)
    h = service.get("/health").json()
    assert h["warm"] is False and h["warmup"] == "warming up (compiling, about 48 s)"
    assert h["workers"][0]["state"] == "warming" and h["workers"][0]["compiling_s"] == 47.6
    assert "Workers: warming up (compiling, about 48 s)." in service.get("/dashboard/").text
    store.set_worker("local:elsewhere:1", READY)
    h = service.get("/health").json()
    assert h["warm"] is True and h["warmup"] == "" and h["workers"][0]["compiling_s"] is None
    assert "Workers: 1 ready." in service.get("/dashboard/").text
    body = {"scene": "hydrostatic", "overrides": {"depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.05}}
    warm_id, cold_id = (service.post("/runs", json=body).json()["id"] for _ in range(2))
    assert store.claim("local:elsewhere:1")["id"] == warm_id and store.claim("local:elsewhere:1")["id"] == cold_id
    store.note_compiling(cold_id, 47.6)
    warm_page = service.get(f"/dashboard/runs/{warm_id}").text
    assert "starting" in warm_page and "compiling" not in warm_page
    assert "starting (compiling on a fresh worker, about 48 s)" in service.get(f"/dashboard/runs/{cold_id}").text
    assert service.get(f"/runs/{cold_id}").json()["progress"]["compiling_s"] == 47.6
    assert service.get(f"/runs/{warm_id}").json()["progress"]["compiling_s"] is None


@pytest.mark.extended
def test_served_worker_warms_before_its_first_run_and_says_so(filled, tmp_path, monkeypatch):
    """`sphflow serve` with one worker on the filled cache: the status goes to warm with the worker
    ready (it loaded the default path's code before claiming), and a run of that path never says
    it compiles."""
    from test_service import Service

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(filled[0]))  # for the service's processes
    service = Service(tmp_path / "runs")
    try:
        deadline = time.monotonic() + 120
        states = []
        while time.monotonic() < deadline:
            h = service.client.get("/health").json()
            states.append(h["warmup"])
            if h["warm"]:
                break
            time.sleep(0.1)
        assert h["warm"] is True and h["warmup"] == "", states
        assert [w["state"] for w in h["workers"]] == ["ready"]
        # on a filled cache a worker only ever loads: never "compiling"
        assert all("compiling" not in s for s in states), states
        run_id = service.client.post("/runs", json={"scene": "hydrostatic", "overrides": {
            "depth": 0.02, "width": 0.02, "dx": 0.002, "t_end": 0.01}}).json()["id"]
        seen = []
        record = service.wait(run_id, lambda r: seen.append(r["progress"]["compiling_s"]) or
                              r["status"] in ("succeeded", "failed"))
        assert record["status"] == "succeeded" and seen and all(s is None for s in seen)
    finally:
        service.stop()


@pytest.mark.extended
def test_two_processes_compiling_at_once_leave_a_sound_cache(tmp_path):
    """Two runs started together on one empty cache, one WCSPH and one ISPH: each compiles the
    functions they share (the same entries, written over each other) and its own signature of
    step_until at the same time (two entries of one index: numba alone leaves that to a race,
    sphflow.engine._jit._save_locked). Then one more process per path compiles nothing, and its
    trajectory is the first one's of that path: to the last bit for WCSPH; to round-off for ISPH,
    whose serial build's step_until runs apart from its own cached code at round-off (found
    2026-12-25: a process that compiles only step_until, its callees loaded, gives the compiling
    run's bits, and every process that loads it gives the same other bits, 1.9e-12 of the largest
    pressure after 20 steps; not traced further). A cache entry naming another function's code would
    be off by far more."""
    cache = tmp_path / "cache"
    env = {**_env(cache), "NUMBA_NUM_THREADS": "1"}
    paths = ({}, {"pressure_solver": "isph"})

    def command(k):
        sets = [a for key, v in {"t_end": 0.01, **paths[k % 2]}.items() for a in ("--set", f"{key}={v}")]
        return [sys.executable, "-c", COUNTED, "run", "dam_break", *sets, "-o", str(tmp_path / f"{k}.nc")]

    both = [subprocess.Popen(command(k), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            for k in (0, 1)]
    results = [p.communicate(timeout=900) for p in both]
    for p, (out, err) in zip(both, results):
        assert p.returncode == 0, err[-3000:]
        assert json.loads(out.splitlines()[-1])["compiles"] > 10  # each compiled the engine itself
    for k in (2, 3):
        again = subprocess.run(command(k), capture_output=True, text=True, env=env, timeout=300)
        assert again.returncode == 0, again.stderr[-3000:]
        assert json.loads(again.stdout.splitlines()[-1]) == {"code": 0, "compiles": 0}
    runs = [sphflow.open_run(tmp_path / f"{k}.nc") for k in range(4)]
    assert runs[0].attrs["numerics_choice"] != runs[1].attrs["numerics_choice"]
    for name in ("x", "y", "vx", "vy", "pressure", "density"):
        np.testing.assert_array_equal(runs[2][name].values, runs[0][name].values, err_msg=name)
        scale = np.abs(runs[1][name].values).max()
        np.testing.assert_allclose(runs[3][name].values, runs[1][name].values, rtol=0, atol=1e-10 * scale,
                                   err_msg=name)


def test_the_shipped_record_has_a_figure_for_every_2d_path_in_both_builds():
    """The progress bar's "about N s" on a machine that has measured nothing yet comes from the
    record shipped with sphflow: every 2D path has one (the 3D paths load the 2D code)."""
    shipped = json.loads(warmup.SHIPPED.read_text())["paths"]
    for name, path in warmup.PATHS.items():
        if path.key[0] == 2:
            figures = shipped.get(name, {})
            assert any(isinstance(figures.get(k), float) and figures[k] > 0 for k in ("alone", "after_others")), name


def test_a_fresh_cache_expects_the_shared_code_too(monkeypatch):
    """A path measured only beside the default path's code (the shipped record's implicit_wcsph,
    48.1 s) compiles on a fresh cache the pair loops every path shares as well: measured 86.7 and
    93.5 s alone (2026-12-25) against 48.1 + 30.4. So its fresh figure is its own plus the default
    path's alone, in its build; a figure measured alone comes first."""
    record = {"dam_break": {"alone": 30.0}, "dam_break_parallel": {"alone": 50.0},
              "implicit_wcsph": {"after_others": 48.0}, "heat_parallel": {"after_others": 11.0}}
    monkeypatch.setattr(warmup, "_records", lambda: [record])
    assert warmup.expected_seconds("implicit_wcsph", fresh=True) == 78.0
    assert warmup.expected_seconds("implicit_wcsph", fresh=False) == 48.0
    assert warmup.expected_seconds("dam_break", fresh=True) == warmup.expected_seconds("dam_break", fresh=False) == 30.0
    if "heat_parallel" in warmup.PATHS:
        assert warmup.expected_seconds("heat_parallel", fresh=True) == 61.0
    record["implicit_wcsph"]["alone"] = 88.0
    assert warmup.expected_seconds("implicit_wcsph", fresh=True) == 88.0
    assert warmup.expected_seconds("isph", fresh=True) is None
