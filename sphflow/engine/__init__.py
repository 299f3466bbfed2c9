"""The compiled engine: every Numba function of sphflow and the records they take.

Nothing here imports from the rest of the package (the spec, scenes, I/O, service), so
an edit outside this folder keeps the compiled cache (:mod:`sphflow.engine._jit`).
Importing this package compiles nothing: ``status`` and ``arrays`` are plain constants.
"""
