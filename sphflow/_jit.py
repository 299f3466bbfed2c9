"""The one place where Numba compilation options are set.

Every compiled function of the engine is decorated with :func:`jit` (serial) or
:func:`pjit` (``prange`` loops). Both cache to disk so a second process starts without
recompiling, and no function is compiled twice with different options (Numba issue 6845
silently drops the parallel build when that happens under ``cache=True``).

``fastmath`` is limited to contraction and reassociation: the ``nnan``/``ninf`` flags
would let LLVM delete the non-finite checks the blow-up detector relies on.
"""

import numba

_FASTMATH = {"contract", "reassoc", "arcp", "nsz"}

jit = numba.njit(cache=True, nogil=True, fastmath=_FASTMATH)
pjit = numba.njit(cache=True, nogil=True, parallel=True, fastmath=_FASTMATH)
# jit_exact: no fastmath at all, for code whose round-off is part of its contract
# (the viscosity laws: the two Mendes-Dutra forms must agree to round-off).
jit_exact = numba.njit(cache=True, nogil=True)

prange = numba.prange
