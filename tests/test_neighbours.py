"""Oracle tier: the cell-linked list finds exactly the pairs a brute-force search finds."""

import numpy as np
import pytest

from sphflow.engine.neighbours import (BALANCE_BLOCK, balanced_row, balanced_span, brute_force_pairs, find_pairs,
                                       make_grid)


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


@pytest.mark.parametrize("n", [1, 127, 128, 129, 1000, 30_444])
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_balanced_order_visits_every_row_once(n, threads):
    """The parallel loops' balanced order: every row once, blocks dealt round to the threads
    (each thread's share of the iterations spans the whole row range), rows in order on one thread."""
    span = balanced_span(n, threads)
    rows = np.array([balanced_row(t, span, threads) for t in range(threads * span)])
    assert np.array_equal(np.sort(rows[rows < n]), np.arange(n))
    if threads == 1:
        assert np.array_equal(rows[:n], np.arange(n))
    elif n >= 4 * threads * BALANCE_BLOCK:
        for k in range(threads):  # thread k's iterations reach into the last quarter of the rows
            own = rows[k * span:(k + 1) * span]
            assert own[own < n].max() > 0.75 * n
