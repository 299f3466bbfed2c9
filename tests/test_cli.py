"""The command line, run as a real process."""

import subprocess
import sys

import sphflow


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "sphflow.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_scenes_lists_every_scene():
    out = _cli("scenes")
    assert out.returncode == 0
    for name in sphflow.scenes.SCENES:
        assert name in out.stdout


def test_scene_spec_is_printed_as_json():
    out = _cli("scenes", "couette")
    assert out.returncode == 0
    assert sphflow.Scenario.model_validate_json(out.stdout).name == "couette"


def test_run_scene_with_overrides(tmp_path):
    nc = tmp_path / "tank.nc"
    out = _cli("run", "hydrostatic", "-o", str(nc), "-q", "--set", "depth=0.03", "--set", "width=0.03",
               "--set", "dx=0.005", "--set", "t_end=0.01", "--set", "numerics.cfl=0.05")
    assert out.returncode == 0, out.stderr
    ds = sphflow.open_run(nc)
    s = sphflow.Scenario.model_validate_json(ds.attrs["scenario"])
    assert s.numerics.cfl == 0.05 and s.t_end == 0.01 and s.dx == 0.005
    assert "particle-steps/s" in out.stderr
    assert "1 thread(s), the serial build" in out.stderr  # a small run: one thread, the serial build


def test_run_spec_file(tmp_path):
    spec = tmp_path / "spec.json"
    spec.write_text(sphflow.scenes.couette(dx=1e-4, t_end=1e-3).model_dump_json())
    nc = tmp_path / "c.nc"
    out = _cli("run", str(spec), "-o", str(nc), "-q", "--set", "t_end=0.002")
    assert out.returncode == 0, out.stderr
    assert float(sphflow.open_run(nc).time[-1]) == 0.002


def test_bad_override_names_field_and_reason(tmp_path):
    out = _cli("run", "poiseuille", "-q", "--set", "numerics.kernel=gaussian", cwd=tmp_path)
    assert out.returncode == 2
    assert "numerics.kernel" in out.stderr and "unknown kernel" in out.stderr
    out = _cli("run", "poiseuille", "-q", "--set", "dx=-1", cwd=tmp_path)
    assert out.returncode == 2 and "dx" in out.stderr and "greater than 0" in out.stderr
    out = _cli("run", "nonsense.json", cwd=tmp_path)
    assert out.returncode != 0 and "neither a built-in scene" in out.stderr


def test_python_m_sphflow_is_the_command_line():
    out = subprocess.run([sys.executable, "-m", "sphflow", "scenes", "couette"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert sphflow.Scenario.model_validate_json(out.stdout).name == "couette"
    bad = subprocess.run([sys.executable, "-m", "sphflow", "run", "poiseuille", "-q", "--set", "dx=-1"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "dx" in bad.stderr


def test_progress_says_what_compiles_until_the_first_steps(tmp_path):
    """The bar's first states are "starting", then "compiling (first run only, about N s)" when the
    run's path is not in the compiled cache (sphflow.warmup) and the first chunk's compile time while
    the rate is measured, or nothing about compiling at all when it is; a time left appears only
    after that, from the steps after the first chunk (this run may end before one is shown)."""
    nc = tmp_path / "tank.nc"
    out = _cli("run", "hydrostatic", "-o", str(nc), "--set", "depth=0.03", "--set", "width=0.03",
               "--set", "dx=0.005", "--set", "t_end=0.05")
    assert out.returncode == 0, out.stderr
    states = [s.rsplit("[", 1)[-1] for s in out.stderr.replace("\r", "\n").splitlines() if "t=" in s]
    first_left = next((i for i, s in enumerate(states) if " left, " in s), len(states))
    cold = any("compiling (first run only" in s for s in states)
    assert first_left > 1 and "starting" in states[0] and "measuring the rate" in states[first_left - 1]
    if cold:
        assert "compiled (" in states[first_left - 1]
        words = ("starting", "compiling (first run only", "compiled (")
        assert all(any(w in s for w in words) for s in states[:first_left]), states[:first_left + 1]
    else:
        assert not any("compil" in s for s in states), states[:first_left + 1]
    assert all(" left, " in s for s in states[first_left:]), states
