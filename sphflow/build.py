"""The engine's two compiled builds: parallel (``prange`` loops on numba's threads) and serial.

A run on one thread (by default every run below 5,000 particles: :mod:`sphflow.numerics`) gains
nothing from the parallel build, and its parallel loops cost a third of the compile
(docs/compile.md). It runs the serial build: the same source files of :mod:`sphflow.engine`
imported a second time, as the package ``sphflow.engine_serial``, whose ``_jit`` compiles the
``pjit`` functions without ``parallel`` and caches them in a folder of its own (numba's cache does
not tell the two apart: numba issue 6845). The modules without parallel loops (the records, the
array table, the status codes; the kernels, the viscosity laws, the cell grid) are one copy for
both: the builds take the same records, and those helpers compile once. The CG loop is not: each
solver module overloads its hooks for its own records, and one copy of them would let the serial
build's solvers take the parallel build's hooks.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
from dataclasses import dataclass
from types import ModuleType

import numba

import sphflow.engine as parallel_engine
from sphflow.engine import _jit

#: modules without parallel loops: one copy serves both builds
SHARED = ("arrays", "state", "status", "kernels", "rheology", "neighbours")
_lock = threading.Lock()


@dataclass(frozen=True)
class Build:
    """One build's entry points, the ones a run calls from Python."""

    name: str
    stepper: ModuleType
    integrator: ModuleType

    @property
    def step_until(self):
        return self.stepper.step_until

    @property
    def sort_by_cell(self):
        return self.integrator.sort_by_cell

    @property
    def evaluate_rates(self):
        return self.integrator.evaluate_rates

    def module(self, name: str) -> ModuleType:
        """This build's copy of the engine module ``name`` (for calling its functions directly)."""
        return importlib.import_module(f"{self.stepper.__package__}.{name}")


def _serial_package() -> ModuleType:
    """``sphflow.engine_serial``: the engine's files imported again, with ``_jit.SERIAL`` true."""
    name = _jit.SERIAL_PACKAGE
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, parallel_engine.__file__,
                                                  submodule_search_locations=list(parallel_engine.__path__))
    package = importlib.util.module_from_spec(spec)
    for shared in SHARED:
        module = importlib.import_module(f"sphflow.engine.{shared}")
        sys.modules[f"{name}.{shared}"] = module
        setattr(package, shared, module)
    sys.modules[name] = package
    parallel_cache = numba.config.CACHE_DIR
    try:
        spec.loader.exec_module(package)
        for module in ("stepper", "integrator"):  # they import every compiled module a run calls
            importlib.import_module(f"{name}.{module}")
    except BaseException:
        for key in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
            del sys.modules[key]
        raise
    finally:
        # the serial _jit pointed numba's process-wide cache folder at its own: its functions now
        # hold theirs, and whatever is decorated later caches where it did before
        numba.config.CACHE_DIR = parallel_cache
    return package


def build_for(threads: int) -> Build:
    """The build a run on ``threads`` threads steps with: serial on one, parallel on more."""
    with _lock:  # the service's workers may start runs from threads at once
        package, name = (parallel_engine, "parallel") if threads > 1 else (_serial_package(), "serial")
        return Build(name, *(importlib.import_module(f"{package.__name__}.{m}") for m in ("stepper", "integrator")))
