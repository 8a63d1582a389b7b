"""Snap 2-D points (e.g. a t-SNE map of encoder features) onto a grid, one point per cell.

:func:`grid_snap` finds the exact least-squares assignment: after min-max scaling of the
points to the unit square, the total squared distance between the points and the centres of
their cells is minimal. :func:`grid_cost` evaluates that objective.

The dense (N, cells) float64 cost matrix (8 * N * cells bytes: 200 MB for 5,000 points) is
solved by ``scipy.optimize.linear_sum_assignment``, warm-started where that pays:

1. an auction (Bertsekas' epsilon-scaling forward auction, vectorised over the bidders,
   each scanning a short list of candidate cells, coarse to fine over halved grids)
   computes approximate cell prices, i.e. approximate dual variables;
2. scipy solves the problem exactly on the reduced costs
   ``cost[i, j] + price[j] - min_k(cost[i, k] + price[k])``, padded with zero rows (dummy
   points for the spare cells) to a square.

In a square problem a constant added to a row or a column changes the total of every
assignment by the same amount, so step 2 returns an optimum of the original costs whatever
the prices (up to the floating-point rounding of the reduced costs); good prices only make
it fast. Step 1 is a heuristic and may stop early. Small problems and evenly spread points
go to scipy directly; two degenerate cases have closed-form optima.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["grid_cost", "grid_snap"]

# Below this many cost entries scipy alone is fast enough.
_DIRECT_ENTRIES = 160_000
# Epsilon schedules of the auction, in squared grid units (adjacent centres are >= 1 apart):
# from the marginal prices on the coarsest grid, and from the upsampled coarser prices.
_FULL_EPS = (100.0, 10.0, 1.0)
_REFINE_EPS = (20.0, 4.0, 1.0, 0.25)
# When few points collide under the marginal prices (see _collisions), a short schedule.
_EASY_EPS = (8.0, 2.0, 0.5)
_EASY_COLLISIONS = 0.45
# With fewer points than cells, the warm start is used for at most this fraction of spare cells.
_MAX_SPARE = 0.25
# Evenly spread points (few collisions on their nearest cells) go to scipy alone below this.
_EASY_DIRECT_ENTRIES = 4_000_000
# The coarse-to-fine recursion stops at grids smaller than this.
_COARSEST_CELLS = 400
# Candidate cells kept per bidder.
_CANDIDATES = 64
# A phase but the last ends once fewer than this fraction of bidders is unassigned; the
# last one ends when all are assigned (a free bidder costs the exact solver a long search).
_STOP_FRACTION = 0.003
# A phase ends after this many rounds anyway (guards against slow price wars).
_MAX_ROUNDS = 1000
_MAX_ROUNDS_LAST = 300
_LAST_STOP_FRACTION = 0.001
# Rows per block when scanning the dense cost matrix (bounds temporary memory).
_BLOCK_ENTRIES = 1 << 22


def grid_snap(points: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Assign each 2-D point its own cell of a ``rows`` x ``cols`` grid, optimally.

    The x coordinates are min-max scaled to [0, 1] across the columns and the y coordinates
    to [0, 1] across the rows (an axis with zero range maps to 0.5). Cell ``(r, c)`` has its
    centre at ``((c + 0.5) / cols, (r + 0.5) / rows)`` in (x, y), so ``r`` grows with y and
    ``c`` with x. The returned assignment minimises the total squared Euclidean distance
    between the scaled points and their cells' centres (an exact optimal linear assignment,
    up to floating-point rounding; see :func:`grid_cost`). Ties between optima are broken
    deterministically. Memory: a float64 matrix of N x rows*cols entries.

    Args:
        points: Array of shape (N, 2) of finite (x, y) coordinates, N <= rows * cols.
        rows: Number of grid rows (>= 1).
        cols: Number of grid columns (>= 1).

    Returns:
        Array of shape (N, 2), dtype int64: the (row, col) of each point's cell. No cell is
        used twice.

    Raises:
        ValueError: If the grid is empty, the points are not an (N, 2) array of finite
            numbers, or there are more points than cells.
    """
    pts = _check_points(points)
    rows, cols = _check_grid(rows, cols)
    n, cells = len(pts), rows * cols
    if n > cells:
        raise ValueError(f"{n} points do not fit a {rows}x{cols} grid ({cells} cells); "
                         "use a larger grid or fewer points")
    if n == 0:
        return np.empty((0, 2), dtype=np.int64)
    flat = _assign(_scale(pts), rows, cols)
    return np.stack(np.divmod(flat, cols), axis=1).astype(np.int64)


def grid_cost(points: np.ndarray, cells: np.ndarray, rows: int, cols: int) -> float:
    """Total squared distance between the scaled points and the centres of their cells.

    This is the objective that :func:`grid_snap` minimises, computed from its definition.

    Args:
        points: Array of shape (N, 2) of finite (x, y) coordinates.
        cells: Integer array of shape (N, 2): the (row, col) of each point's cell.
        rows: Number of grid rows.
        cols: Number of grid columns.

    Returns:
        The sum over points of the squared distance to their cell's centre, in the scaled
        unit square.

    Raises:
        ValueError: If the arrays have the wrong shape or a cell is outside the grid.
    """
    pts = _check_points(points)
    rows, cols = _check_grid(rows, cols)
    cells = np.asarray(cells)
    if cells.shape != pts.shape or not np.issubdtype(cells.dtype, np.integer):
        raise ValueError(f"cells must be an integer array of shape {pts.shape}, "
                         f"got {cells.dtype} {cells.shape}")
    if len(pts) == 0:
        return 0.0
    if (cells < 0).any() or (cells >= (rows, cols)).any():
        raise ValueError(f"cells must lie in the {rows}x{cols} grid")
    scaled = _scale(pts)
    centres = (cells[:, ::-1] + 0.5) / np.array([cols, rows])
    return float(((scaled - centres) ** 2).sum())


def _check_points(points: np.ndarray) -> np.ndarray:
    """Return ``points`` as a float64 (N, 2) array, or raise ValueError."""
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"points must be a numeric array of shape (N, 2): {exc}") from None
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points must be finite (found NaN or infinity)")
    return pts


def _check_grid(rows: int, cols: int) -> tuple[int, int]:
    """Return the grid size as ints, or raise ValueError if it is not a positive size."""
    for name, value in (("rows", rows), ("cols", cols)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(rows), int(cols)


def _scale(pts: np.ndarray) -> np.ndarray:
    """Min-max scale each axis to [0, 1]; an axis with zero range maps to 0.5."""
    lo, span = pts.min(0), np.ptp(pts, axis=0)
    safe = np.where(span > 0, span, 1.0)
    return np.where(span > 0, (pts - lo) / safe, 0.5)


def _assign(scaled: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """The optimal cell (flat index ``r * cols + c``) of each scaled point."""
    n, cells = len(scaled), rows * cols
    unit = float(max(rows, cols))
    # an axis matters only if it varies and the grid has more than one cell along it
    matters = (np.ptp(scaled, axis=0) > 0) & (np.array([cols, rows]) > 1)
    if not matters.any():
        # all points are alike: any n cheapest cells, in any order, are optimal
        return np.argsort(_cost_matrix(scaled[:1], rows, cols, unit)[0], kind="stable")[:n]
    if n == cells and min(rows, cols) == 1:
        # a full line of cells: for a convex cost the sorted matching is optimal
        flat = np.empty(n, dtype=np.int64)
        flat[np.argsort(scaled[:, 0 if rows == 1 else 1], kind="stable")] = np.arange(n)
        return flat
    if _scipy_alone(scaled, rows, cols):
        return linear_sum_assignment(_cost_matrix(scaled, rows, cols, unit))[1]
    return _solve_warm(scaled, rows, cols)


def _scipy_alone(scaled: np.ndarray, rows: int, cols: int) -> bool:
    """Whether scipy without a warm start is likely the faster exact solver.

    It is for small problems, and when the points spread evenly (few share their nearest
    cell) and either the problem is moderate or spare cells keep its augmenting paths
    short. The warm start's dummy points for many spare cells cost more than they save.
    """
    n, cells = len(scaled), rows * cols
    if n * cells <= _DIRECT_ENTRIES or n < (1.0 - _MAX_SPARE) * cells:
        return True
    nearest = (np.zeros(rows), np.zeros(cols))  # zero prices: each point's nearest cell
    if _collisions(scaled, *nearest, float(max(rows, cols))) > _EASY_COLLISIONS:
        return False
    return n < cells or n * cells <= _EASY_DIRECT_ENTRIES


def _cost_matrix(scaled: np.ndarray, rows: int, cols: int, unit: float,
                 square: bool = False) -> np.ndarray:
    """Squared distances (N, rows * cols) to the cell centres, the unit square scaled by ``unit``.

    A constant factor does not change the optimal assignment. With ``unit`` = max(rows, cols)
    of the finest grid, adjacent centres there are at least 1 apart, which sets the scale of
    the auction's epsilons. With ``square``, zero rows (dummy points that take the free
    cells) pad the matrix to a square: the real points' optimal cells stay the same.
    """
    n, cells = len(scaled), rows * cols
    dx = scaled[:, 0, None] * unit - (np.arange(cols) + 0.5) * (unit / cols)
    dy = scaled[:, 1, None] * unit - (np.arange(rows) + 0.5) * (unit / rows)
    out = np.zeros((cells if square else n, cells))
    np.add((dy * dy)[:, :, None], (dx * dx)[:, None, :], out=out[:n].reshape(n, rows, cols))
    return out


def _solve_warm(scaled: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Exact assignment (cell per point) via auction prices and scipy on reduced costs."""
    unit = float(max(rows, cols))
    cost = _cost_matrix(scaled, rows, cols, unit, square=True)
    prices = _prices(scaled, rows, cols, unit, cost[:len(scaled)])
    cost += prices
    cost -= cost.min(axis=1, keepdims=True)
    return linear_sum_assignment(cost)[1][:len(scaled)]


def _prices(scaled: np.ndarray, rows: int, cols: int, unit: float,
            cost: np.ndarray | None = None) -> np.ndarray:
    """Approximate optimal cell prices: a starting guess refined by the auction.

    The guess is the marginal prices if they nearly balance the demand already, or if the
    grid is small; otherwise the prices of a random quarter of the points on a grid of half
    the rows and columns (recursively), interpolated.

    Args:
        scaled: Points in the unit square, shape (N, 2).
        rows: Grid rows.
        cols: Grid columns.
        unit: Length unit of the costs (the finest grid's max(rows, cols)).
        cost: The squared cost matrix of these points, if already computed.

    Returns:
        Prices, shape (rows * cols,), in the units of ``cost``.
    """
    if cost is None:
        cost = _cost_matrix(scaled, rows, cols, unit)
    row_prices, col_prices = _marginal_prices(scaled, rows, cols, unit)
    coarse_rows, coarse_cols = (rows + 1) // 2, (cols + 1) // 2
    if _collisions(scaled, row_prices, col_prices, unit) <= _EASY_COLLISIONS:
        # the marginal prices nearly balance the demand: only local corrections are left
        prices, schedule = np.add.outer(row_prices, col_prices).ravel(), _EASY_EPS
    elif coarse_rows * coarse_cols < _COARSEST_CELLS:
        prices, schedule = np.add.outer(row_prices, col_prices).ravel(), _FULL_EPS
    else:
        share = coarse_rows * coarse_cols / (rows * cols)
        pick = np.random.default_rng(0).choice(len(scaled), max(1, round(share * len(scaled))),
                                               replace=False)
        coarse = _prices(scaled[np.sort(pick)], coarse_rows, coarse_cols, unit)
        prices, schedule = _upsample(coarse, coarse_rows, coarse_cols, rows, cols), _REFINE_EPS
    _auction(cost, prices, schedule)
    return prices


def _upsample(prices: np.ndarray, rows: int, cols: int, out_rows: int,
              out_cols: int) -> np.ndarray:
    """Bilinear interpolation (linear extrapolation at the border) of prices to a finer grid."""
    grid = prices.reshape(rows, cols)
    grid = _interp_axis(grid, out_cols)
    return _interp_axis(grid.T, out_rows).T.ravel()


def _interp_axis(values: np.ndarray, size: int) -> np.ndarray:
    """Resample the last axis from centres (i + 0.5) / k to centres (j + 0.5) / size."""
    k = values.shape[-1]
    if k == 1:
        return np.repeat(values, size, axis=-1)
    pos = (np.arange(size) + 0.5) * (k / size) - 0.5
    left = np.clip(np.floor(pos).astype(np.int64), 0, k - 2)
    w = pos - left
    return values[..., left] * (1.0 - w) + values[..., left + 1] * w


def _marginal_prices(scaled: np.ndarray, rows: int, cols: int,
                     unit: float) -> tuple[np.ndarray, np.ndarray]:
    """Row and column prices solving the y and x marginals separately (1-D transports).

    Cell (r, c) costs ``row_prices[r] + col_prices[c]``.
    """
    col_prices = _prices_1d(scaled[:, 0] * unit, cols, unit / cols)
    row_prices = _prices_1d(scaled[:, 1] * unit, rows, unit / rows)
    return row_prices, col_prices


def _collisions(scaled: np.ndarray, row_prices: np.ndarray, col_prices: np.ndarray,
                unit: float) -> float:
    """Fraction of points whose favourite cell (under separable prices) another point shares.

    With zero prices (nearest cells) about 1/e for evenly spread points; with the marginal
    prices about 1/e for points spread like the product of their marginals; near 1 when
    the points are clustered.
    """
    def favourite(z: np.ndarray, prices: np.ndarray) -> np.ndarray:
        centres = (np.arange(len(prices)) + 0.5) * (unit / len(prices))
        return np.argmin((z[:, None] * unit - centres) ** 2 + prices, axis=1)

    cell = favourite(scaled[:, 1], row_prices) * len(col_prices) + favourite(scaled[:, 0],
                                                                             col_prices)
    return 1.0 - len(np.unique(cell)) / len(cell)


def _prices_1d(z: np.ndarray, bins: int, width: float) -> np.ndarray:
    """Bin prices that make sorted points fill equal-sized bins of the given width in order.

    Between bins b and b+1 the boundary t lies midway between the last point of bin b and
    the first of bin b+1; the price step makes t equally costly in both bins.
    """
    zs = np.sort(z)
    n = len(zs)
    ends = np.rint(np.arange(1, bins) * (n / bins)).astype(np.int64).clip(1, max(1, n - 1))
    t = 0.5 * (zs[ends - 1] + zs[ends]) if n > 1 else np.full(bins - 1, zs[0])
    centre = (np.arange(bins) + 0.5) * width
    # price step p[b+1] - p[b] = (t - c[b])^2 - (t - c[b+1])^2
    step = (t - centre[:-1]) ** 2 - (t - centre[1:]) ** 2
    return np.concatenate([[0.0], np.cumsum(step)])


def _candidates(cost: np.ndarray, prices: np.ndarray, who: np.ndarray,
                k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k cheapest cells of each bidder in ``who`` and the cost+price of the next one.

    Prices only rise during the auction, so the returned bound stays a lower bound of every
    non-candidate cell's cost+price.
    """
    cand = np.empty((len(who), k), dtype=np.int64)
    bound = np.empty(len(who))
    step = max(1, _BLOCK_ENTRIES // cost.shape[1])
    for s in range(0, len(who), step):
        value = cost[who[s:s + step]] + prices
        part = np.argpartition(value, k, axis=1)
        cand[s:s + step] = part[:, :k]
        bound[s:s + step] = np.take_along_axis(value, part[:, k:k + 1], axis=1)[:, 0]
    return cand, bound


class _Bidders:
    """The auction's bidders: the points (rows of ``cost``) and dummies for the spare cells.

    A point keeps a list of candidate cells, a lower bound for all other cells and a fixed
    tie-breaking jitter. Dummies are identical (every cell costs them just its price), so
    they bid together: the free ones take the cheapest cells that no dummy holds.
    """

    def __init__(self, cost: np.ndarray, prices: np.ndarray, k: int) -> None:
        self.cost, self.prices, self.k = cost, prices, k
        self.points = len(cost)  # bidders from here on are dummies
        self.cand, self.bound = _candidates(cost, prices, np.arange(self.points), k)
        # pseudo-random jitter in [0, 1): identical points spread over tied cells
        self.jitter = np.random.default_rng(0).random((self.points, k))

    def held_value(self, who: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Cost + price of the cells that the bidders ``who`` hold."""
        cell = held[who]
        value = self.prices[cell]
        point = who < self.points
        value[point] += self.cost[who[point], cell[point]]
        return value

    def best_min(self, who: np.ndarray) -> np.ndarray:
        """A lower bound of each bidder's cheapest cost + price (exact if it is a candidate)."""
        best = np.full(len(who), self.prices.min())
        point = who < self.points
        best[point] = np.minimum(self._values(who[point])[1].min(axis=1),
                                 self.bound[who[point]])
        return best

    def bids(self, who: np.ndarray, eps: float,
             owner: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The bidders ``who`` reordered, each one's chosen cell and its bid for it.

        A bid is the price at which the chosen cell is still within eps of the bidder's
        next best option.
        """
        points, dummies = who[who < self.points], who[who >= self.points]
        cell, bid = self._point_bids(points, eps)
        dummy_cell, dummy_bid = self._dummy_bids(len(dummies), eps, owner)
        return (np.concatenate([points, dummies]), np.concatenate([cell, dummy_cell]),
                np.concatenate([bid, dummy_bid]))

    def _values(self, who: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate cells of the points ``who`` and their current cost + price."""
        cand = self.cand[who]
        return cand, self.cost[who[:, None], cand] + self.prices[cand]

    def _point_bids(self, who: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
        cand, value = self._values(who)
        chosen, value_j, second = self._choose(who, cand, value, eps)
        stale = second > self.bound[who]
        if stale.any():  # a non-candidate might be better: rescan those points' rows
            again = who[stale]
            self.cand[again], self.bound[again] = _candidates(self.cost, self.prices, again,
                                                              self.k)
            cand2, value2 = self._values(again)
            chosen[stale], value_j[stale], second[stale] = self._choose(again, cand2, value2,
                                                                        eps)
        return chosen, self.prices[chosen] + (second - value_j) + eps

    def _choose(self, who: np.ndarray, cand: np.ndarray, value: np.ndarray,
                eps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pick a cell within eps/2 of the best (jittered): it, its value, the others' best."""
        idx = np.arange(len(who))
        pick = np.argmin(value + self.jitter[who] * (0.5 * eps), axis=1)
        value_j = value[idx, pick]
        value[idx, pick] = np.inf
        return cand[idx, pick], value_j, value.min(axis=1)

    def _dummy_bids(self, count: int, eps: float,
                    owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``count`` free dummies take the cheapest cells not held by a dummy.

        Each bids eps above the next cheapest such cell, its best alternative.
        """
        if count == 0:
            return np.empty(0, dtype=np.int64), np.empty(0)
        price = np.where(owner < self.points, self.prices, np.inf)
        order = np.argpartition(price, count)
        return order[:count], np.full(count, price[order[count]] + eps)


def _auction(cost: np.ndarray, prices: np.ndarray, schedule: tuple[float, ...]) -> None:
    """Raise ``prices`` (in place) by an epsilon-scaling forward auction.

    Bidders (the rows of ``cost``, plus a zero-cost dummy per spare cell) bid for cells in
    synchronous rounds; the highest bid wins a cell and evicts its previous owner. Each
    phase keeps the owners that are still eps-happy with the new, smaller epsilon and ends
    when few bidders are left unassigned.
    """
    cells = cost.shape[1]
    if cells < 3:  # a bidder needs two candidates and a bound
        return
    bidders = _Bidders(cost, prices, min(_CANDIDATES, cells - 1))
    owner = np.full(cells, -1, dtype=np.int64)   # cell -> bidder
    held = np.full(cells, -1, dtype=np.int64)    # bidder -> cell
    for phase, eps in enumerate(schedule):
        has = np.flatnonzero(held >= 0)
        unhappy = has[bidders.held_value(has, held) > bidders.best_min(has) + eps]
        owner[held[unhappy]] = -1
        held[unhappy] = -1
        free = np.flatnonzero(held < 0)
        last = phase == len(schedule) - 1
        enough = max(1, (_LAST_STOP_FRACTION if last else _STOP_FRACTION) * cells)
        for _ in range(_MAX_ROUNDS_LAST if last else _MAX_ROUNDS):
            if len(free) < enough:
                break
            free = _bid_round(bidders, free, eps, owner, held)


def _bid_round(bidders: _Bidders, free: np.ndarray, eps: float, owner: np.ndarray,
               held: np.ndarray) -> np.ndarray:
    """One synchronous round: the free bidders bid; returns the bidders free afterwards."""
    free, cell, bid = bidders.bids(free, eps, owner)
    order = np.lexsort((-bid, cell))            # per cell, highest bid first
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell[order[1:]] != cell[order[:-1]]
    win = order[first]
    won, winners = cell[win], free[win]
    bidders.prices[won] = bid[win]
    evicted = owner[won]
    evicted = evicted[evicted >= 0]
    held[evicted] = -1
    owner[won] = winners
    held[winners] = won
    lost = np.ones(len(free), dtype=bool)
    lost[win] = False
    return np.concatenate([free[lost], evicted])
