"""Shared fixtures. Runs write into pytest's tmp_path; nothing is left in runs/.

With ``SPHFLOW_RECORD_DIR`` set, every trajectory a test writes through the runner is
copied there as ``<test id>-<k>.nc`` (see ``benchmarks/compare_trajectories.py``): the
record of one code version to compare another against, run by run.
"""

import math
import os
import re
import shutil
from pathlib import Path

import pytest

import sphflow
from sphflow.fields import fluid_mask
from sphflow.validation import relative_l2  # noqa: F401 - re-exported for the tests


def fluid_rows(ds):
    """Boolean mask of fluid particles in a trajectory."""
    return fluid_mask(ds)


def stiff_slump(j: float, t_end: float = 0.6, output_interval: float = 0.02, **numerics):
    """The stability sweep's Mendes-Dutra column (n = 0.5, tau0 = 0.1 rho g H, jump number ``j``),
    H = W = 0.1 m at H/dx = 10: the stiff slump of the implicit viscous and pressure tests."""
    h = 0.1
    gamma = math.sqrt(9.81 / h)
    tau0 = 0.1 * 1000.0 * 9.81 * h
    law = {"model": "mendes_dutra", "J": j, "n": 0.5, "shear_rate_scale": gamma, "viscosity_scale": tau0 / gamma}
    return sphflow.scenes.slump(column_width=h, column_height=h, dx=h / 10, rheology=law, t_end=t_end,
                                output_interval=output_interval, **numerics)


def dense_operator(sim, dt):
    """The implicit viscous step's operator ``B - I`` as a dense matrix over the fluid rows' x and
    y components, mass-scaled (:func:`dense.implicit_operator` less ``M``)."""
    import numpy as np

    from dense import implicit_operator
    from sphflow.fields import FLUID

    mass = sim.state.mass[sim.state.kind == FLUID]
    return implicit_operator(sim, dt, 2) - np.diag(np.repeat(mass, 2))


@pytest.fixture
def tmp_nc(tmp_path):
    return tmp_path / "run.nc"


@pytest.fixture(autouse=True)
def _record_trajectories(monkeypatch, request):
    record = os.environ.get("SPHFLOW_RECORD_DIR")
    if not record:
        yield
        return
    from sphflow import runner

    original = runner._frame_loop
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.nodeid)
    count = [0]

    def recording(scenario, path, progress):
        try:
            return original(scenario, path, progress)
        finally:
            if Path(path).exists():
                Path(record).mkdir(parents=True, exist_ok=True)
                shutil.copy(path, Path(record) / f"{name}-{count[0]}.nc")
                count[0] += 1

    monkeypatch.setattr(runner, "_frame_loop", recording)
    yield
