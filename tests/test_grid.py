"""The point grid (fastslam.core.grid) finds exactly what a brute-force range test finds."""

import numpy as np
import pytest

from fastslam.core.grid import PointGrid


@pytest.mark.parametrize("seed", range(4))
def test_within_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-300, 500, (3000, 2))
    centres = np.concatenate([rng.uniform(-400, 600, (200, 2)), [[1e6, -1e6], [-1e5, 0.0]]])
    radius = 35.0
    rows, idx = PointGrid(points, cell_m=40.0).within(centres, radius)
    d2 = np.sum((centres[:, None] - points[None]) ** 2, axis=-1)
    want_rows, want_idx = np.nonzero(d2 <= radius * radius)
    assert rows.size > 100
    np.testing.assert_array_equal(rows, want_rows)
    np.testing.assert_array_equal(idx, want_idx)


def test_points_exactly_on_the_radius_are_in():
    points = np.array([[3.0, 4.0], [0.0, 5.0], [5.0, 0.1]])
    _, idx = PointGrid(points, cell_m=5.0).within(np.zeros((1, 2)), 5.0)
    assert idx.tolist() == [0, 1]


def test_a_radius_beyond_the_cell_is_refused():
    with pytest.raises(ValueError, match="exceeds the cell"):
        PointGrid(np.zeros((2, 2)), cell_m=1.0).within(np.zeros((1, 2)), 1.5)
    with pytest.raises(ValueError, match="cell_m"):
        PointGrid(np.zeros((2, 2)), cell_m=0.0)
