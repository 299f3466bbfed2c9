"""The notebooks in examples/ run top to bottom in a fresh kernel (nbclient), so they cannot
rot: each holds its run to its reference with an assert, and a failing cell fails the test."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))


def test_there_are_examples():
    assert {p.name for p in NOTEBOOKS} >= {"dam_break.ipynb", "slump.ipynb"}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    # run in a scratch folder: whatever a notebook writes stays out of the repository
    # a cell that raises (an assert against the reference among them) raises CellExecutionError here
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
