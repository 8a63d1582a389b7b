"""Time grid_snap against scipy's dense linear_sum_assignment: `python scripts/bench_grid.py`.

Prints a Markdown table: for each case (N points into a rows x cols grid) and kind of points
(uniform in a square, or clustered like a t-SNE map: a mixture of 10 Gaussian blobs), the
median seconds of scipy (building the dense squared-distance matrix and solving it) and of
grid_snap, and whether both assignments have the same total cost (relative 1e-9).

scipy runs in a child process, once first: a run longer than --repeat-below seconds is not
repeated (the table says "1 run"), and one longer than --scipy-timeout is abandoned.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import time

import numpy as np
import scipy
from scipy.optimize import linear_sum_assignment

from cody_tools.analysis.grid import grid_cost, grid_snap

CASES = ((600, 30, 20), (2500, 50, 50), (5000, 100, 50))
KINDS = ("uniform", "clustered")


def make_points(kind: str, n: int, seed: int) -> np.ndarray:
    """Uniform points in the unit square, or a mixture of 10 Gaussian blobs."""
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        return rng.random((n, 2))
    centres = rng.normal(size=(10, 2)) * 10.0
    return centres[rng.integers(0, 10, n)] + rng.normal(size=(n, 2))


def scipy_snap(points: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """The reference: scipy on the dense (N, rows*cols) squared-distance matrix."""
    lo, span = points.min(0), np.ptp(points, axis=0)
    scaled = np.where(span > 0, (points - lo) / np.where(span > 0, span, 1.0), 0.5)
    dx = scaled[:, 0, None] - (np.arange(cols) + 0.5) / cols
    dy = scaled[:, 1, None] - (np.arange(rows) + 0.5) / rows
    cost = ((dy * dy)[:, :, None] + (dx * dx)[:, None, :]).reshape(len(points), -1)
    return np.stack(np.divmod(linear_sum_assignment(cost)[1], cols), axis=1)


def _scipy_child(points: np.ndarray, rows: int, cols: int, conn) -> None:
    start = time.perf_counter()
    cells = scipy_snap(points, rows, cols)
    conn.send((time.perf_counter() - start, cells))
    conn.close()


def time_scipy(points: np.ndarray, rows: int, cols: int,
               timeout: float) -> tuple[float | None, np.ndarray | None]:
    """Seconds and cells of one scipy run in a child process; (None, None) after timeout."""
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_scipy_child, args=(points, rows, cols, child))
    proc.start()
    child.close()
    result = parent.recv() if parent.poll(timeout) else (None, None)
    proc.join(timeout=1.0)
    if proc.is_alive():
        proc.terminate()
        proc.join()
    return result


def time_grid_snap(points: np.ndarray, rows: int, cols: int) -> tuple[float, np.ndarray]:
    start = time.perf_counter()
    cells = grid_snap(points, rows, cols)
    return time.perf_counter() - start, cells


def bench_case(n: int, rows: int, cols: int, kind: str, args: argparse.Namespace) -> str:
    """One Markdown table row."""
    points = make_points(kind, n, seed=n + rows)
    ours = [time_grid_snap(points, rows, cols) for _ in range(args.repeats)]
    ours_s = statistics.median(t for t, _ in ours)
    ours_cost = grid_cost(points, ours[0][1], rows, cols)

    first_s, ref_cells = time_scipy(points, rows, cols, args.scipy_timeout)
    if first_s is None:
        return (f"| {n} into {rows}x{cols} | {kind} | > {args.scipy_timeout:.0f} (gave up) "
                f"| {ours_s:.3f} | > {args.scipy_timeout / ours_s:.0f}x | n/a |")
    runs = [first_s]
    if first_s < args.repeat_below:
        runs += [time_scipy(points, rows, cols, args.scipy_timeout)[0]
                 for _ in range(args.repeats - 1)]
    scipy_s = statistics.median(runs)
    note = "" if len(runs) > 1 else " (1 run)"
    ref_cost = grid_cost(points, ref_cells, rows, cols)
    rel = abs(ours_cost - ref_cost) / ref_cost
    equal = "yes" if rel <= 1e-9 else f"NO (rel. diff {rel:.1e})"
    return (f"| {n} into {rows}x{cols} | {kind} | {scipy_s:.3f}{note} | {ours_s:.3f} "
            f"| {scipy_s / ours_s:.1f}x | {equal} ({ours_cost:.10g}) |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per timing (median)")
    parser.add_argument("--repeat-below", type=float, default=20.0,
                        help="repeat scipy only if its first run took less (seconds)")
    parser.add_argument("--scipy-timeout", type=float, default=600.0,
                        help="abandon a scipy run after this many seconds")
    parser.add_argument("--cases", default=",".join(f"{n}:{r}x{c}" for n, r, c in CASES),
                        help="comma-separated N:ROWSxCOLS")
    args = parser.parse_args()
    cases = []
    for spec in args.cases.split(","):
        n, grid = spec.split(":")
        rows, cols = grid.split("x")
        cases.append((int(n), int(rows), int(cols)))

    print(f"numpy {np.__version__}, scipy {scipy.__version__}, {os.cpu_count()} CPUs; "
          f"medians of {args.repeats} runs\n")
    print("| case | points | scipy (s) | grid_snap (s) | speed-up | equal cost (total) |")
    print("|---|---|---|---|---|---|")
    for n, rows, cols in cases:
        for kind in KINDS:
            print(bench_case(n, rows, cols, kind, args), flush=True)


if __name__ == "__main__":
    main()
