"""grid_snap: exact least-squares snapping of 2-D points onto grid cells."""

from itertools import permutations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from cody_tools.analysis import grid as grid_module
from cody_tools.analysis.grid import grid_cost, grid_snap

# "direct": the defaults (small inputs go straight to scipy); "warm": the auction warm start
# forced on every input without a closed-form optimum, coarse to fine down to tiny grids;
# "warm_full": the same but never the short schedule for evenly spread points.
MODES = ["direct", "warm", "warm_full"]


@pytest.fixture(params=MODES)
def mode(request, monkeypatch):
    if request.param != "direct":
        monkeypatch.setattr(grid_module, "_scipy_alone", lambda *args: False)
        monkeypatch.setattr(grid_module, "_COARSEST_CELLS", 16)
    if request.param == "warm_full":
        monkeypatch.setattr(grid_module, "_EASY_COLLISIONS", -1.0)
    return request.param


def reference_cost(points, rows, cols):
    """Dense (N, rows*cols) squared distances, straight from the documented definition."""
    pts = np.asarray(points, dtype=float)
    lo, span = pts.min(0), pts.max(0) - pts.min(0)
    scaled = np.where(span > 0, (pts - lo) / np.where(span > 0, span, 1.0), 0.5)
    r, c = np.divmod(np.arange(rows * cols), cols)
    centres = np.stack([(c + 0.5) / cols, (r + 0.5) / rows], axis=1)
    return ((scaled[:, None, :] - centres[None, :, :]) ** 2).sum(-1)


def brute_force_cost(points, rows, cols):
    """Minimum total cost over all injections of the points into the cells."""
    cost = reference_cost(points, rows, cols)
    n = len(points)
    injections = np.array(list(permutations(range(rows * cols), n)))
    return cost[np.arange(n), injections].sum(axis=1).min()


def scipy_cost(points, rows, cols):
    cost = reference_cost(points, rows, cols)
    r, c = linear_sum_assignment(cost)
    return cost[r, c].sum()


def assert_valid(cells, n, rows, cols):
    assert cells.shape == (n, 2)
    assert np.issubdtype(cells.dtype, np.integer)
    assert (cells >= 0).all() and (cells[:, 0] < rows).all() and (cells[:, 1] < cols).all()
    assert len({(r, c) for r, c in cells.tolist()}) == n, "a cell is used twice"


def snapped_cost(points, rows, cols):
    cells = grid_snap(points, rows, cols)
    assert_valid(cells, len(points), rows, cols)
    return grid_cost(points, cells, rows, cols)


def clustered(n, rng, blobs=10):
    """A t-SNE-like map: a mixture of Gaussian blobs."""
    centres = rng.normal(size=(blobs, 2)) * 10
    return centres[rng.integers(0, blobs, n)] + rng.normal(size=(n, 2))


@pytest.mark.parametrize("rows, cols", [(2, 3), (3, 3), (1, 6), (2, 2), (6, 1)])
def test_equals_brute_force_on_tiny_inputs(mode, rows, cols):
    for seed in range(3):
        rng = np.random.default_rng(seed)
        for n in range(1, min(6, rows * cols) + 1):
            for points in (rng.random((n, 2)),                       # generic
                           rng.integers(0, 3, (n, 2)).astype(float)):  # ties and duplicates
                expected = brute_force_cost(points, rows, cols)
                assert snapped_cost(points, rows, cols) == pytest.approx(expected, rel=1e-12,
                                                                          abs=1e-15)


@pytest.mark.parametrize("n, rows, cols, kind", [
    (200, 15, 15, "uniform"), (200, 15, 15, "clustered"),
    (300, 20, 15, "uniform"), (300, 20, 15, "clustered"),
    (225, 15, 15, "clustered"), (180, 15, 15, "tight"),
    (300, 15, 20, "duplicates"),
])
def test_matches_scipy_optimum(mode, n, rows, cols, kind):
    rng = np.random.default_rng(n + rows)
    points = {"uniform": lambda: rng.random((n, 2)),
              "clustered": lambda: clustered(n, rng),
              "tight": lambda: (rng.normal(size=(3, 2)) * 10)[rng.integers(0, 3, n)]
              + rng.normal(size=(n, 2)) * 1e-3,
              "duplicates": lambda: np.round(rng.normal(size=(n, 2)) * 2)}[kind]()
    expected = scipy_cost(points, rows, cols)
    assert snapped_cost(points, rows, cols) == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("kind", ["gaussian", "clustered"])
def test_matches_scipy_on_the_default_warm_path(kind, monkeypatch):
    # 600 crowded points into 600 cells: with the default settings the auction runs
    calls = []
    auction = grid_module._auction
    monkeypatch.setattr(grid_module, "_auction",
                        lambda *args: calls.append(args[2]) or auction(*args))
    rng = np.random.default_rng(7)
    points = rng.normal(size=(600, 2)) if kind == "gaussian" else clustered(600, rng)
    assert snapped_cost(points, 30, 20) == pytest.approx(scipy_cost(points, 30, 20), rel=1e-9)
    assert calls


def test_every_cell_used_once_when_full(mode):
    rng = np.random.default_rng(3)
    cells = grid_snap(clustered(12 * 17, rng), 12, 17)
    assert_valid(cells, 12 * 17, 12, 17)
    assert sorted(map(tuple, cells.tolist())) == [(r, c) for r in range(12) for c in range(17)]


@pytest.mark.parametrize("n, rows, cols", [(9, 3, 3), (40, 7, 9), (63, 7, 9)])
def test_all_points_equal(mode, n, rows, cols):
    points = np.full((n, 2), 3.25)
    assert snapped_cost(points, rows, cols) == pytest.approx(scipy_cost(points, rows, cols),
                                                             rel=1e-12)


@pytest.mark.parametrize("rows, cols, expected", [(5, 7, (2, 3)), (3, 3, (1, 1)), (1, 1, (0, 0))])
def test_one_point_takes_the_centre_cell(rows, cols, expected):
    assert grid_snap(np.array([[-4.0, 17.0]]), rows, cols).tolist() == [list(expected)]


def test_one_point_on_an_even_grid_takes_a_cell_nearest_the_centre():
    (r, c), = grid_snap(np.array([[1.0, 2.0]]), 4, 6).tolist()
    assert r in (1, 2) and c in (2, 3)


def test_zero_range_x_axis(mode):
    rng = np.random.default_rng(5)
    points = np.column_stack([np.full(150, 2.0), rng.random(150)])
    assert snapped_cost(points, 12, 14) == pytest.approx(scipy_cost(points, 12, 14), rel=1e-9)


def test_collinear_points(mode):
    t = np.random.default_rng(6).random(200)
    points = np.column_stack([t, 3.0 * t - 1.0])
    assert snapped_cost(points, 15, 15) == pytest.approx(scipy_cost(points, 15, 15), rel=1e-9)


@pytest.mark.parametrize("n, rows, cols", [(300, 1, 300), (300, 300, 1), (250, 1, 300)])
def test_single_row_or_column(mode, n, rows, cols):
    points = clustered(n, np.random.default_rng(12))
    assert snapped_cost(points, rows, cols) == pytest.approx(scipy_cost(points, rows, cols),
                                                             rel=1e-9)


def test_an_axis_that_does_not_matter(mode):
    # one row of cells: y only adds a constant per point, and x does not vary either
    rng = np.random.default_rng(13)
    points = np.column_stack([np.full(40, 1.5), rng.random(40)])
    assert snapped_cost(points, 1, 50) == pytest.approx(scipy_cost(points, 1, 50), rel=1e-12)


def test_orientation_corners():
    # (x, y): min x -> column 0, max x -> last column; min y -> row 0, max y -> last row
    points = np.array([[-1.0, 10.0], [5.0, 10.0], [-1.0, 30.0], [5.0, 30.0]])
    cells = grid_snap(points, 4, 6).tolist()
    assert cells == [[0, 0], [0, 5], [3, 0], [3, 5]]


def test_orientation_follows_axes_on_a_full_grid():
    # a point lattice snaps onto itself: row grows with y, column with x
    r, c = np.divmod(np.random.default_rng(8).permutation(20), 5)
    points = np.column_stack([c * 2.0, r * 0.5])
    assert grid_snap(points, 4, 5).tolist() == np.column_stack([r, c]).tolist()


def test_no_points_gives_an_empty_array():
    cells = grid_snap(np.empty((0, 2)), 3, 4)
    assert cells.shape == (0, 2) and np.issubdtype(cells.dtype, np.integer)
    assert grid_cost(np.empty((0, 2)), cells, 3, 4) == 0.0


def test_too_many_points_says_so():
    with pytest.raises(ValueError) as info:
        grid_snap(np.random.default_rng(0).random((600, 2)), 20, 15)
    message = str(info.value)
    assert "600" in message and "20x15" in message and "300" in message
    assert "\n" not in message


@pytest.mark.parametrize("points, rows, cols", [
    (np.zeros((3, 2)), 0, 4),
    (np.zeros((3, 2)), 2, -1),
    (np.zeros((3, 2)), 2.5, 3),
    (np.zeros((3, 2)), True, 3),
    (np.zeros((3, 3)), 2, 2),
    (np.zeros(4), 2, 2),
    (np.zeros((2, 2, 2)), 2, 2),
    (np.array([[0.0, 1.0], [np.nan, 2.0]]), 2, 2),
    (np.array([[0.0, np.inf], [1.0, 2.0]]), 2, 2),
    ([["a", "b"]], 2, 2),
])
def test_bad_inputs_raise_value_error(points, rows, cols):
    with pytest.raises(ValueError):
        grid_snap(points, rows, cols)


def test_grid_cost_follows_the_definition():
    points = np.array([[0.0, 0.0], [2.0, 1.0], [1.0, 4.0]])
    cells = np.array([[0, 0], [1, 2], [3, 1]])
    # scaled: (0, 0), (1, 0.25), (0.5, 1); centres of a 4x3 grid: x (c+.5)/3, y (r+.5)/4
    expected = ((0 - 1 / 6) ** 2 + (0 - 1 / 8) ** 2 + (1 - 5 / 6) ** 2 + (0.25 - 3 / 8) ** 2
                + (0.5 - 1 / 2) ** 2 + (1 - 7 / 8) ** 2)
    assert grid_cost(points, cells, 4, 3) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("cells", [np.array([[0, 0], [4, 0]]), np.array([[0, 0], [0, -1]]),
                                   np.array([[0, 0]]), np.array([[0.0, 0.0], [1.0, 1.0]])])
def test_grid_cost_rejects_bad_cells(cells):
    with pytest.raises(ValueError):
        grid_cost(np.array([[0.0, 0.0], [1.0, 1.0]]), cells, 4, 3)


def test_invariant_to_positive_affine_maps_of_each_axis():
    rng = np.random.default_rng(9)
    points = clustered(500, rng)
    moved = points * np.array([1e5, 3e-4]) + np.array([-7e6, 12.0])
    assert snapped_cost(moved, 25, 20) == pytest.approx(snapped_cost(points, 25, 20), rel=1e-9)


def test_deterministic():
    points = clustered(700, np.random.default_rng(10))
    assert np.array_equal(grid_snap(points, 25, 28), grid_snap(points, 25, 28))


def test_warm_modes_run_the_coarse_to_fine_auction(mode, monkeypatch):
    calls = []
    auction = grid_module._auction
    monkeypatch.setattr(grid_module, "_auction",
                        lambda cost, prices, schedule: calls.append((cost.shape, schedule))
                        or auction(cost, prices, schedule))
    points = clustered(200, np.random.default_rng(11))
    assert snapped_cost(points, 15, 15) == pytest.approx(scipy_cost(points, 15, 15), rel=1e-9)
    grids = [shape[1] for shape, _ in calls]
    if mode == "direct":
        assert grids == []
    elif mode == "warm":  # a coarse level may find its points spread evenly and stop there
        assert grids[-2:] == [64, 225]
    else:  # 15x15 <- 8x8 <- 4x4
        assert grids == [16, 64, 225]
