"""Compile ahead: the paths a run may take, their warm-up, and the record of their compile times.

Numba compiles the engine once per *path*: the types of the records a run steps with pick the
compiled signatures (the viscous record: explicit, implicit, implicit WCSPH's; the pressure
record: WCSPH, ISPH, implicit WCSPH), the thread count the build (serial on one thread, parallel
on more: :mod:`sphflow.build`), and the code lands in the on-disk cache
(:data:`sphflow.engine._jit.CACHE_DIR`, one folder per engine source, the serial build's inside it). :data:`PATHS` names one
tiny scene per path a user may take; warming a path runs that scene a few steps through the
runner, in process, so it compiles exactly what a run of that kind compiles (`sphflow compile`,
and the service's workers before their first run: :func:`warm_up`).

Each compile is measured (numba's compile events, outermost ones only) and recorded in
``CACHE_DIR / "compile_times.json"``, by path: ``alone``, the seconds it took on a cache with
nothing of the engine in it yet, and ``after_others``, with another path's code already there (the
helpers they share are then loaded, not compiled). :func:`expected_seconds` reads the figure
from this cache folder's record, else from the newest record of an older engine's cache folder
beside it, else from the record measured on the 2-core machine kind that ships with sphflow
(``sphflow/data/compile_times.json``).

Whether a run will compile (:class:`CompileWatch`) is numba's own answer, not the record's:
the cache index of :func:`sphflow.engine.stepper.step_until`, the run's one stepping loop, is
looked up for the exact signature the run's records give it (every entry point a path calls
from Python is compiled by the same first run, so that entry stands for the path). It looks at
numba's index format (``numba.core.caching``); should that change, a run is taken to compile.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
from numba.core import event

from sphflow.engine import _jit

RECORD_NAME = "compile_times.json"
SHIPPED = Path(__file__).resolve().parent / "data" / RECORD_NAME
#: the seconds before a compile counts as one in the record (loading cached code compiles nothing,
#: but a stray small helper might: it must not stand for the path's figure)
MEASURED_ABOVE_S = 0.5


@dataclass(frozen=True)
class WarmPath:
    """One compiled path: a tiny built-in scene that takes it, and what a run must resolve to
    (dimension, viscous step, pressure solver, heat, compiled build) to take it."""

    name: str
    what: str
    scene: str
    overrides: dict[str, Any]
    key: tuple[int, str, str, bool, str]

    def scenario(self):
        from sphflow.overrides import from_scene

        # a few steps and two frames: the compile, and the first frame's output, are what count;
        # the thread count picks the build (sphflow.build): one for the serial, every core for the parallel
        threads = 1 if self.key[4] == "serial" else numba.config.NUMBA_NUM_THREADS
        return from_scene(self.scene, {"t_end": 0.002, "output_interval": 0.002, "numerics.threads": threads,
                                       **self.overrides})


_A = 0.05715  # the dam break's column width (Martin & Moyce's a)
_STIFF = {"model": "mendes_dutra", "J": 1e4, "n": 0.5, "tau0": 98.1, "K": 10.0}
#: (name, what, scene, overrides, (dimension, viscous step, pressure solver, heat)) of each path's serial build
_KINDS = (
    ("dam_break", "2D WCSPH dam break, explicit viscosity (the default path)",
     "dam_break", {"dx": _A / 4}, (2, "explicit", "wcsph", False)),
    ("implicit_viscosity", "the implicit viscous step (a stiff Mendes-Dutra slump, J = 1e4)",
     "slump", {"dx": 0.02, "rheology": _STIFF}, (2, "implicit", "wcsph", False)),
    ("isph", "ISPH (numerics.pressure = {\"solver\": \"isph\"})",
     "dam_break", {"dx": _A / 4, "numerics.pressure": {"solver": "isph"}}, (2, "explicit", "isph", False)),
    ("implicit_wcsph", "implicit WCSPH (numerics.pressure = {\"solver\": \"implicit_wcsph\"})",
     "dam_break", {"dx": _A / 4, "numerics.pressure": {"solver": "implicit_wcsph"}},
     (2, "implicit", "implicit_wcsph", False)),
    ("heat", "heat: the 2D melting object", "melting", {"dx": 0.02}, (2, "explicit", "wcsph", True)),
    ("dam_break_3d", "3D WCSPH dam break", "dam_break", {"dx": _A / 4, "dim": 3}, (3, "explicit", "wcsph", False)),
    ("melting_3d", "3D heat: the melting box", "melting", {"dx": 0.025, "dim": 3}, (3, "explicit", "wcsph", True)),
)
#: every path a run may take: each kind in the serial build (runs on one thread: every run below 5,000
#: particles by default) and, on a machine with more than one core, in the parallel build (``NAME_parallel``)
PATHS: dict[str, WarmPath] = {p.name: p for p in (
    *(WarmPath(name, what + ", serial build", scene, overrides, (*key, "serial"))
      for name, what, scene, overrides, key in _KINDS),
    *(WarmPath(f"{name}_parallel", what + ", parallel build", scene, overrides, (*key, "parallel"))
      for name, what, scene, overrides, key in _KINDS if numba.config.NUMBA_NUM_THREADS > 1),
)}
DEFAULT = "dam_break"


def path_key(scenario) -> tuple[int, str, str, bool, str]:
    """(dimension, viscous step, pressure solver, heat, build) of a *resolved* scenario."""
    num = scenario.numerics
    build = "serial" if num.threads == 1 else "parallel"
    return scenario.dim, num.viscosity_solver, num.pressure.solver, scenario.heat is not None, build


def path_for(scenario) -> str:
    """The path a *resolved* scenario takes: the one with its build, dimension, viscous step, pressure
    solver and heat, else the nearest in its build (the pressure solver weighs most, then the viscous step)."""
    key = path_key(scenario)
    weights = (1, 4, 8, 2, 16)
    return max(PATHS.values(), key=lambda p: sum(w for w, a, b in zip(weights, p.key, key) if a == b)).name


# ---------------------------------------------------------------------------- the record


def record_path(cache_dir: Path | None = None) -> Path:
    return Path(cache_dir or _jit.CACHE_DIR) / RECORD_NAME


def _read(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data.get("paths", {}) if isinstance(data, dict) else {}


def _records() -> list[dict]:
    """The records to read a figure from, best first: this cache folder's, the older engines'
    beside it (newest first), the shipped one."""
    current = Path(_jit.CACHE_DIR)
    try:
        others = sorted((p for p in current.parent.glob(f"numba-*/{RECORD_NAME}") if p.parent != current),
                        key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        others = []
    return [_read(p) for p in (record_path(), *others, SHIPPED)]


def expected_seconds(path: str, fresh: bool) -> float | None:
    """The last measured compile time of ``path`` [s]: on a fresh cache (``alone``) or beside
    another path's code (``after_others``). A fresh cache whose path was measured only beside others
    compiles the code every path shares first: that figure plus its build's default path alone."""
    records = _records()

    def figure(name: str, kind: str) -> float | None:
        for rec in records:
            value = rec.get(name, {}).get(kind)
            if isinstance(value, (int, float)) and math.isfinite(value) and value > 0:
                return float(value)
        return None

    alone, after = figure(path, "alone"), figure(path, "after_others")
    if not fresh:
        return after if after is not None else alone
    if alone is not None or after is None or path not in PATHS:
        return alone if alone is not None else after
    base = DEFAULT if PATHS[path].key[4] == "serial" else f"{DEFAULT}_parallel"
    shared = figure(base, "alone") if base != path else None
    return after + shared if shared is not None else after


def record(path: str, seconds: float, fresh: bool) -> None:
    """Note ``seconds`` of compiling ``path`` in this cache folder's record (silently not, where
    the folder cannot be written: the code is then not cached either)."""
    target = record_path()
    try:
        import fcntl

        with open(target.with_suffix(".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # workers warming at once each add their own path
            paths = _read(target)
            entry = paths.setdefault(path, {})
            entry["alone" if fresh else "after_others"] = round(float(seconds), 1)
            entry["measured"] = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
            data = {"engine": target.parent.name.removeprefix("numba-"), "paths": paths}
            tmp = target.with_suffix(f".tmp.{os.getpid()}")
            tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
            os.replace(tmp, target)
    except OSError:
        pass


# ---------------------------------------------------------------------------- numba's cache


def _signature(sim) -> tuple | None:
    """The argument types ``step_until`` gets from a Simulation (its compiled signature)."""
    import numba
    from numba.core.typing.typeof import Purpose

    try:
        return tuple(numba.typeof(a, Purpose.argument) for a in sim.step_arguments(0.0, 1))
    except Exception:  # noqa: BLE001 - a value numba cannot type: the run would say so itself
        return None


def _cache_state(sim, sig: tuple | None = None) -> tuple[bool, bool]:
    """(cold, fresh) for a Simulation not yet started: whether ``step_until`` has neither loaded nor
    cached code for the signature its records give it, and whether it has none for any signature."""
    step_until = sim.build.step_until
    try:
        sig = sig or _signature(sim)
        if sig in step_until.overloads:
            return False, False
        cache = step_until._cache
        index = cache._cache_file._load_index()
        key = cache._index_key(sig, step_until.targetctx.codegen())
        return key not in index, not index and not step_until.overloads
    except Exception:  # noqa: BLE001 - another numba: take it to compile, as on a fresh cache
        return True, not getattr(step_until, "overloads", None)


class _CompileTimer(event.TimingListener):
    """Numba's outermost compile events: their total wall time and their number."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def on_start(self, e):
        self.count += 1
        super().on_start(e)

    @property
    def seconds(self) -> float:
        return self.duration if self.done else 0.0


class CompileWatch:
    """Around one run (the runner's frame loop): what it will compile, told to the progress
    before anything compiles, and the measured compile time recorded after.

    ``cold`` is numba's answer (the module docstring); ``expected_s`` the recorded figure for the
    run's path when cold, None when the cache holds its code. A progress callable with a
    ``starting(expected_s)`` method gets it once, before the first compiled call."""

    def __init__(self, sim, progress=None):
        self.path = path_for(sim.scenario)
        # only a run of the path's own kind stands for its figure (another's is told the nearest)
        self.exact = PATHS[self.path].key == path_key(sim.scenario)
        self.cold, self.fresh = _cache_state(sim)
        self.expected_s = (expected_seconds(self.path, self.fresh) or math.nan) if self.cold else None
        self.timer = _CompileTimer()
        starting = getattr(progress, "starting", None)
        if starting is not None:
            starting(self.expected_s)

    @property
    def compile_s(self) -> float:
        return self.timer.seconds

    def __enter__(self) -> CompileWatch:
        event.register("numba:compile", self.timer)
        return self

    def __exit__(self, *exc) -> None:
        event.unregister("numba:compile", self.timer)
        if self.cold and self.exact and self.compile_s > MEASURED_ABOVE_S:
            record(self.path, self.compile_s, self.fresh)


def compiling_text(expected_s: float | None) -> str:
    """The progress bar's and the dashboard's words for a run that compiles: "compiling (first run
    only, about N s)", N the recorded figure (:func:`expected_seconds`)."""
    if expected_s is None or not math.isfinite(expected_s):
        return "compiling (first run only)"
    return f"compiling (first run only, about {expected_s:.0f} s)"


# ---------------------------------------------------------------------------- warming up


@dataclass
class Plan:
    """What warming ``names`` will do: each path's state now and its expected seconds."""

    names: list[str]
    cold: dict[str, bool] = field(default_factory=dict)
    expected: dict[str, float] = field(default_factory=dict)
    shares: dict[str, str] = field(default_factory=dict)  # a path whose code an earlier cold one compiles

    def state(self, name: str) -> str:
        if self.cold[name]:
            return f"to compile, about {self.expected[name]:.0f} s"
        return f"compiled with {self.shares[name]}" if name in self.shares else "cached"

    @property
    def compile_s(self) -> float:
        """The expected compile time of the cold paths, all together [s] (0: nothing to compile)."""
        return sum(self.expected[n] for n in self.names if self.cold[n])


def plan(names: list[str] | None = None) -> Plan:
    """The cold paths of ``names`` (default all) and their expected seconds, in order: the first
    cold one on a fresh cache at its ``alone`` figure, the rest at ``after_others``."""
    from sphflow.runner import Simulation

    names = list(names or PATHS)
    unknown = [n for n in names if n not in PATHS]
    if unknown:
        raise KeyError(f"unknown path {', '.join(unknown)}; the paths: {', '.join(PATHS)}")
    out = Plan(names)
    fresh_now: dict[str, bool] = {}  # by build: whether its cache folder holds nothing yet
    compiled_before: dict = {}  # the (build, signature)s an earlier path of the plan compiles, and that path
    for name in names:
        build = PATHS[name].key[4]
        sim = Simulation(PATHS[name].scenario(), start=False)
        sig = _signature(sim)
        cold, fresh = _cache_state(sim, sig)
        fresh_now[build] = fresh_now.get(build, fresh) and fresh
        if cold and sig is not None and (build, sig) in compiled_before:
            # paths that share their compiled code (2D and 3D today) compile it once
            cold, out.shares[name] = False, compiled_before[build, sig]
        out.cold[name] = cold
        out.expected[name] = (expected_seconds(name, fresh_now[build]) or 0.0) if cold else 1.0
        if cold:
            fresh_now[build] = False  # its code is there for the next one
            compiled_before[build, sig] = name
    return out


def warm_path(name: str) -> tuple[float, int]:
    """Run ``name``'s tiny scene in process (its code compiled, or loaded, into this process and the
    on-disk cache); returns (seconds of compiling, compile events): (0, 0) when it was cached."""
    from sphflow.runner import run_to_file

    timer = _CompileTimer()
    with tempfile.TemporaryDirectory(prefix="sphflow-warmup-") as tmp, \
            event.install_listener("numba:compile", timer):
        run_to_file(PATHS[name].scenario(), Path(tmp) / "warmup.nc")
    return timer.seconds, timer.count


def warm_up(names: list[str] | None = None, *, progress: bool = False, stopping=lambda: False) -> dict[str, dict]:
    """Warm ``names`` (default all paths) in order; with ``progress`` a terminal bar over them, each
    with its expected seconds. Returns, per path, ``{"seconds", "compiled", "expected"}``."""
    p = plan(names)
    results: dict[str, dict] = {}
    bar = _Bar(p) if progress else None
    try:
        for name in p.names:
            if stopping():
                break
            if bar is not None:
                bar.begin(name)
            t0 = time.perf_counter()
            compile_s, events = warm_path(name)
            wall = time.perf_counter() - t0
            results[name] = {"seconds": wall, "compile_s": compile_s, "compiled": events > 0,
                             "expected": p.expected[name] if p.cold[name] else None}
            if bar is not None:
                bar.end(name, results[name])
    finally:
        if bar is not None:
            bar.close()
    return results


class _Bar:
    """tqdm over the paths, in expected seconds: it moves while a path compiles (up to its figure)."""

    def __init__(self, p: Plan):
        from tqdm import tqdm

        self.plan, self.tqdm = p, tqdm
        self.total = sum(max(p.expected[n], 1.0) for n in p.names)
        self.bar = tqdm(total=round(self.total, 1), unit="s", dynamic_ncols=True,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]")
        self.done = 0.0
        self.k = 0
        self.stop = threading.Event()
        self.ticker = None

    def begin(self, name: str) -> None:
        self.k += 1
        share = max(self.plan.expected[name], 1.0)
        cold = self.plan.cold[name]
        self.bar.set_description_str(f"path {self.k}/{len(self.plan.names)} {name}")
        self.bar.set_postfix_str(f"{'compiling' if cold else 'loading'}, about {self.plan.expected[name]:.0f} s",
                                 refresh=True)
        start = time.monotonic()

        def tick():
            while not self.stop.wait(0.5):
                self.bar.n = round(self.done + min(time.monotonic() - start, 0.95 * share), 1)
                self.bar.refresh()

        self.stop.clear()
        self.ticker = threading.Thread(target=tick, daemon=True)
        self.ticker.start()

    def end(self, name: str, result: dict) -> None:
        self.stop.set()
        self.ticker.join()
        self.done += max(self.plan.expected[name], 1.0)
        self.bar.n = round(self.done, 1)
        if result["compiled"]:
            told = result["expected"]
            line = (f"{name}: compiled in {result['compile_s']:.1f} s"
                    + (f" (expected about {told:.0f} s)" if told else "") + f"; {result['seconds']:.1f} s in all")
        else:
            line = f"{name}: cached ({result['seconds']:.1f} s)"
        self.tqdm.write(line, file=sys.stderr)
        self.bar.refresh()

    def close(self) -> None:
        self.stop.set()
        self.bar.close()
