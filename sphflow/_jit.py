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
a folder named by a hash of the source files compiled code can depend on: the modules
that use this one and every package module they import from (constants such as the
particle kinds are frozen into the machine code); an edit to any of them starts a fresh
cache, while edits to the service or the command line keep it. It sits under ``NUMBA_CACHE_DIR`` when that is set, else beside the package
in ``__pycache__``. (Numba's setting is process-wide: other code that caches after
``import sphflow`` caches there too.)
"""

import hashlib
import os
import re
from pathlib import Path

import numba

_PACKAGE = Path(__file__).resolve().parent


_IMPORT = re.compile(r"^\s*from sphflow\.(\w+) import", re.MULTILINE)


def _compiled_sources() -> list[Path]:
    """This file, the modules that import it and, transitively, the package modules they import."""
    texts = {p.stem: p.read_text() for p in _PACKAGE.glob("*.py")}
    todo = [name for name, text in texts.items() if "sphflow._jit import" in text] + ["_jit"]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen or name not in texts:
            continue
        seen.add(name)
        todo.extend(_IMPORT.findall(texts[name]))
    return sorted(_PACKAGE / f"{name}.py" for name in seen)


def _source_hash() -> str:
    digest = hashlib.sha256()
    for path in _compiled_sources():
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


_base = os.environ.get("NUMBA_CACHE_DIR") or str(_PACKAGE / "__pycache__")
numba.config.CACHE_DIR = str(Path(_base) / f"numba-{_source_hash()}")

_FASTMATH = {"contract", "reassoc", "arcp", "nsz"}

jit = numba.njit(cache=True, nogil=True, fastmath=_FASTMATH)
pjit = numba.njit(cache=True, nogil=True, parallel=True, fastmath=_FASTMATH)
# jit_exact: no fastmath at all, for code whose round-off is part of its contract
# (the viscosity laws: the two Mendes-Dutra forms must agree to round-off).
jit_exact = numba.njit(cache=True, nogil=True)

prange = numba.prange
