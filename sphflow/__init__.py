"""sphflow: weakly compressible SPH for viscoplastic fluids (Paiva et al.; Mendes & Dutra 2004).

Library entry points::

    import sphflow
    scenario = sphflow.scenes.poiseuille(width=1e-3, dx=2.5e-5)
    ds = sphflow.run(scenario, output="runs/poiseuille.nc", progress=True)
    ds = sphflow.open_run("runs/poiseuille.nc")
    ds.sph.frame(-1), ds.sph.energy(), ds.sph.plot("speed")   # the ds.sph accessor (sphflow.accessor)
"""

from sphflow.version import __version__  # noqa: E402,F401

import os  # noqa: E402

# Numba runs its prange loops on GNU OpenMP here, whose idle threads spin by default.
# Measured on the 2-core CI kind, 5.8k dam break, one other busy process: 2 threads gave
# 0.71 M particle-steps/s spinning against 1.11 M waiting passively (1 thread: 1.15 M);
# on a quiet machine passive waiting costs 6 % (1.90 M against 2.02 M). A user's own
# setting wins; it must be made before the first parallel loop runs.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from sphflow.spec import Scenario  # noqa: E402
from sphflow.trajectory import open_run  # noqa: E402
from sphflow.runner import Progress, RunCancelled, SimulationError, run  # noqa: E402
from sphflow import scenes  # noqa: E402
from sphflow.sweeps import sweep  # noqa: E402
from sphflow import accessor  # noqa: E402,F401 - registers the ds.sph accessor

__all__ = ["Scenario", "run", "open_run", "scenes", "SimulationError", "RunCancelled", "Progress", "sweep", "__version__"]
