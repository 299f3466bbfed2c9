"""The one place where Numba compilation options are set.

Every compiled function of the engine is decorated with :func:`jit` (serial) or
:func:`pjit` (``prange`` loops). Both cache to disk so a second process starts without
recompiling, and no function is compiled twice with different options (Numba issue 6845
silently drops the parallel build when that happens under ``cache=True``).

``fastmath`` is limited to contraction and reassociation: the ``nnan``/``ninf`` flags
would let LLVM delete the non-finite checks the blow-up detector relies on.

Numba checks a cached function against its own source file only: a cached caller keeps
an inlined copy of a callee from another module after that module changes (seen here:
new viscosity laws ran as Newtonian until the cache was cleared). So the cache lives in
a folder named by a hash of every source file of this package, ``sphflow/engine``, which
imports nothing from above it (tests/test_engine_boundary.py): an edit to any engine
file starts a fresh cache, while edits to the spec, the scenes, the command line, the
service or their docs keep it. Processes may share it (the test run's two workers, the
service's): each cache entry is saved under a lock (:func:`_save_locked`). It sits under
``NUMBA_CACHE_DIR`` when that is set, else in ``sphflow/engine/__pycache__``; of the other
cache folders there, the two used last are kept (a developer switching between branches)
and older ones are removed. (Numba's setting is process-wide: other code that caches after
``import sphflow`` caches there too.)
"""

import hashlib
import itertools
import os
import shutil
from pathlib import Path

import numba
from numba.core import caching

try:
    import fcntl
except ImportError:  # not POSIX: numba's own save, one compiling process at a time
    fcntl = None

_PACKAGE = Path(__file__).resolve().parent
_KEEP_OTHERS = 2  # stale cache folders kept besides the current one


def compiled_sources() -> list[Path]:
    """The files the compiled code is built from: every module of the engine package."""
    return sorted(_PACKAGE.glob("*.py"))


def source_hash() -> str:
    digest = hashlib.sha256()
    for path in compiled_sources():
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _prune_stale(base: Path, current: Path) -> None:
    """Remove cache folders of older engine sources, keeping the ``_KEEP_OTHERS`` used last."""
    try:
        others = sorted((p for p in base.glob("numba-*") if p.is_dir() and p != current),
                        key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    for stale in others[_KEEP_OTHERS:]:
        shutil.rmtree(stale, ignore_errors=True)  # another process may be removing it too


def _save_locked(self, key, data):
    """numba's ``IndexDataCacheFile.save``, safe for processes sharing one cache: the index is read,
    extended and written under an exclusive lock on the function's own lock file (numba reads it,
    picks the first free data file name and writes it back whole, so two processes compiling
    different signatures of one function at once could each drop the other's entry or take the same
    file name: an entry naming the other's code), and the code is written before the index names it."""
    with open(self._index_path + ".lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            overloads = self._load_index()
            name = overloads.get(key)
            if name is None:
                taken = set(overloads.values())
                name = next(n for n in map(self._data_name, itertools.count(1)) if n not in taken)
            self._save_data(name, data)
            if overloads.get(key) != name:
                overloads[key] = name
                self._save_index(overloads)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


#: the package name of the serial build: these same files imported a second time (sphflow.build)
SERIAL_PACKAGE = "sphflow.engine_serial"
#: whether this copy of the engine is the serial build: ``pjit`` then compiles without ``parallel``
SERIAL = __package__ == SERIAL_PACKAGE

if fcntl is not None:
    caching.IndexDataCacheFile.save = _save_locked

_base = Path(os.environ.get("NUMBA_CACHE_DIR") or _PACKAGE / "__pycache__")
#: this engine source's cache folder (the parallel build's; the serial build's is its ``serial`` folder)
ENGINE_CACHE_DIR = _base / f"numba-{source_hash()}"
CACHE_DIR = ENGINE_CACHE_DIR / "serial" if SERIAL else ENGINE_CACHE_DIR
numba.config.CACHE_DIR = str(CACHE_DIR)  # (sphflow.build puts the parallel one back after this import)
try:  # mark it used now, for the pruning of the others
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    os.utime(ENGINE_CACHE_DIR)
except OSError:
    pass
if not SERIAL:
    _prune_stale(_base, CACHE_DIR)

_FASTMATH = {"contract", "reassoc", "arcp", "nsz"}

jit = numba.njit(cache=True, nogil=True, fastmath=_FASTMATH)
# the prange loops: parallel, except in the serial build (where prange is range)
pjit = numba.njit(cache=True, nogil=True, parallel=not SERIAL, fastmath=_FASTMATH)
# jit_exact: no fastmath at all, for code whose round-off is part of its contract
# (the viscosity laws: the two Mendes-Dutra forms must agree to round-off).
jit_exact = numba.njit(cache=True, nogil=True)
# jit_inline: the serial orchestration (a step body, a solver's outer loop), inlined into the
# compiled caller's IR. Numba links every callee's code into its caller and compiles the caller's
# whole module again, so each level of calls between step_until and the pair loops compiled them
# all once more (docs/compile.md). (Not for the pair loops' helpers: inlined so, 7 % slower steps.)
jit_inline = numba.njit(cache=True, nogil=True, fastmath=_FASTMATH, inline="always")

prange = numba.prange
