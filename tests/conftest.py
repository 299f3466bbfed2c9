"""Shared fixtures. Runs write into pytest's tmp_path; nothing is left in runs/."""

import pytest

from sphflow.validation import relative_l2  # noqa: F401 - re-exported for the tests


def fluid_rows(ds):
    """Boolean mask of fluid particles in a trajectory."""
    return ds["kind"].values == 0




@pytest.fixture
def tmp_nc(tmp_path):
    return tmp_path / "run.nc"
