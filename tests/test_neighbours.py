"""Oracle tier: the cell-linked list finds exactly the pairs a brute-force search finds."""

import numpy as np
import pytest

from sphflow.engine.neighbours import brute_force_pairs, find_pairs, make_grid


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("periodic", [False, True])
def test_cell_list_matches_brute_force(dim, periodic):
    rng = np.random.default_rng(7 + dim + 10 * periodic)
    lo = np.zeros(dim)
    hi = np.array([1.0, 0.8, 0.6][:dim])
    h = 0.13
    n = 400 if dim == 2 else 700
    pts = rng.uniform(lo, hi, size=(n, dim))
    # put some particles exactly on faces and cell boundaries
    pts[:5, 0] = hi[0]
    pts[5:10, 0] = 0.0
    per = [periodic] + [False] * (dim - 1)
    grid = make_grid(lo, hi, per, h, dim)
    pos = np.zeros((n, 3))
    pos[:, :dim] = pts
    found = find_pairs(pos, grid, h)
    expected = brute_force_pairs(pts, h, lo, hi - lo, per)
    assert found == expected
    assert len(expected) > n  # the test exercises real neighbourhoods


def test_periodic_axis_needs_three_cells():
    with pytest.raises(ValueError, match="three kernel radii"):
        make_grid([0.0, 0.0], [0.2, 1.0], [True, False], 0.1, 2)
