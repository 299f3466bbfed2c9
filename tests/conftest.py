"""Shared fixtures. Runs write into pytest's tmp_path; nothing is left in runs/."""

import numpy as np
import pytest


def fluid_rows(ds):
    """Boolean mask of fluid particles in a trajectory."""
    return ds["kind"].values == 0


def relative_l2(u, u_ref):
    return float(np.sqrt(np.sum((u - u_ref) ** 2) / np.sum(u_ref**2)))


@pytest.fixture
def tmp_nc(tmp_path):
    return tmp_path / "run.nc"
