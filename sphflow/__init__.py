"""sphflow: weakly compressible SPH for viscoplastic fluids (Paiva et al.; Mendes & Dutra 2004).

Library entry points::

    import sphflow
    scenario = sphflow.scenes.poiseuille(width=1e-3, dx=2.5e-5)
    ds = sphflow.run(scenario, output="runs/poiseuille.nc", progress=True)
    ds = sphflow.open_run("runs/poiseuille.nc")
"""

__version__ = "0.1.0"

from sphflow.spec import Scenario  # noqa: E402
from sphflow.trajectory import open_run  # noqa: E402
from sphflow.runner import Progress, SimulationError, run  # noqa: E402
from sphflow import scenes  # noqa: E402

__all__ = ["Scenario", "run", "open_run", "scenes", "SimulationError", "Progress", "__version__"]
