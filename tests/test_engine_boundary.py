"""The engine boundary: everything compiled lives in ``sphflow/engine`` and imports nothing
above it, so the compiled cache is keyed by that folder alone (``sphflow.engine._jit``)."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import sphflow

PACKAGE = Path(sphflow.__file__).resolve().parent
ENGINE = PACKAGE / "engine"


def _imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
        elif isinstance(node, ast.Import):
            names.extend(a.name for a in node.names)
    return names


def test_engine_imports_nothing_above_it():
    outside = {p.name: [m for m in _imports(p) if m.startswith("sphflow") and not m.startswith("sphflow.engine")]
               for p in ENGINE.glob("*.py")}
    assert {k: v for k, v in outside.items() if v} == {}


def test_the_engine_imports_itself_relatively_so_the_serial_build_is_whole():
    """The serial build imports the engine's files again as another package (sphflow.build): an
    absolute ``sphflow.engine`` import inside would hand it a parallel module. In a fresh process:
    every compiled function of the serial build is its own, compiled without parallel loops, and
    caches in the serial folder; the parallel build's are parallel; numba's folder is put back."""
    absolute = {p.name: [m for m in _imports(p) if m.startswith("sphflow")] for p in ENGINE.glob("*.py")}
    assert {k: v for k, v in absolute.items() if v} == {}
    code = """
import sys, numba
from numba.core.registry import CPUDispatcher
import sphflow.engine._jit as jit
from sphflow.build import build_for
before = numba.config.CACHE_DIR
serial, parallel = build_for(1), build_for(2)
assert numba.config.CACHE_DIR == before == str(jit.CACHE_DIR)
for package, flag in (("sphflow.engine_serial", False), ("sphflow.engine", True)):
    modules = {k: m for k, m in sys.modules.items() if k.startswith(package + ".")}
    for key, module in modules.items():
        for name, f in vars(module).items():
            if isinstance(f, CPUDispatcher) and f.py_func.__module__ == key:
                assert f.py_func.__globals__ is vars(module), name
                if f.targetoptions.get("parallel") is not None:
                    assert bool(f.targetoptions["parallel"]) == flag, (key, name)
                cache = f._cache._cache_path
                assert cache.startswith(str(jit.CACHE_DIR / "serial") if not flag else before), (key, name, cache)
                assert flag or "/serial/" in cache + "/", (key, name, cache)
    print(package, len(modules))
print(serial.name, parallel.name, serial.stepper.__name__, parallel.stepper.__name__)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split("\n")[-2] == "serial parallel sphflow.engine_serial.stepper sphflow.engine.stepper"


def test_nothing_compiled_outside_the_engine():
    compiled = []
    for path in PACKAGE.rglob("*.py"):
        if ENGINE in path.parents:
            continue
        text = path.read_text()
        # a compiling decorator taken from the engine's _jit, or numba's own (reading _jit.CACHE_DIR is fine)
        if re.search(r"from sphflow\.engine\._jit import .*\b(p?jit|jit_exact|jit_inline)\b", text) \
                or "numba.njit" in text or "@njit" in text or "@numba.jit" in text:
            compiled.append(path.name)
    assert compiled == []


def _hash_of(tree: Path, cache: Path) -> tuple[str, list[str]]:
    code = ("import sphflow.engine._jit as j, pathlib; "
            "print(j.source_hash()); print(pathlib.Path(j.CACHE_DIR).parent)")
    env = {**os.environ, "PYTHONPATH": str(tree), "NUMBA_CACHE_DIR": str(cache)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                         cwd=tree).stdout.split()
    return out[0], sorted(p.name for p in cache.glob("numba-*"))


def test_cache_key_follows_the_engine_only(tmp_path):
    tree = tmp_path / "tree"
    shutil.copytree(PACKAGE, tree / "sphflow", ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"
    before, _ = _hash_of(tree, cache)
    # a description in the spec, a scene and the CLI: the compiled cache stays
    for name in ("spec.py", "scenes.py", "cli.py"):
        path = tree / "sphflow" / name
        path.write_text(path.read_text() + "\n# an edit outside the engine\n")
    assert _hash_of(tree, cache)[0] == before
    # an edit to the pair loop: a fresh cache
    forces = tree / "sphflow" / "engine" / "forces.py"
    forces.write_text(forces.read_text() + "\n# an edit to the engine\n")
    after, folders = _hash_of(tree, cache)
    assert after != before
    assert folders == sorted([f"numba-{before}", f"numba-{after}"])


def test_stale_cache_folders_are_pruned(tmp_path):
    cache = tmp_path / "cache"
    for k in range(5):
        stale = cache / f"numba-stale{k}"
        stale.mkdir(parents=True)
        (stale / "index.nbi").write_text("x")
        os.utime(stale, (1e9 + k, 1e9 + k))  # stale4 used last
    current, folders = _hash_of(PACKAGE.parent, cache)
    assert folders == sorted([f"numba-{current}", "numba-stale4", "numba-stale3"])
