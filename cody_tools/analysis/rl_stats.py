"""Few-seed statistics of RL returns (Agarwal et al. 2021, via rliable): the interquartile mean
and the probability of improvement, each with a stratified bootstrap 95% interval.

rliable (and the pandas it needs) is imported inside the functions, so importing this module
costs nothing.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

REPS = 2000          # bootstrap replications of every interval
CONFIDENCE = 0.95
SEED = 0             # every interval draws from its own RandomState(SEED): same input, same output


@dataclass
class Estimate:
    """A point estimate and its bootstrap interval (None with one seed in any arm)."""

    value: float
    low: float | None = None
    high: float | None = None


def _bootstrap(scores, func) -> tuple[float, float]:
    """The percentile interval of ``func`` over stratified bootstrap resamples of ``scores``
    (one array, or a tuple of arrays resampled independently)."""
    from rliable import library

    # rliable's independent bootstrap (two arms: P(A > B)) draws its indices from numpy's global
    # RNG whatever random_state says, so the interval depended on what ran before in the process:
    # seed the global RNG for the call, and put back what it was
    saved = np.random.get_state()
    np.random.seed(SEED)
    try:
        with warnings.catch_warnings():  # arch warns that random_state is deprecated: the seed still holds
            warnings.simplefilter("ignore", FutureWarning)
            _, intervals = library.get_interval_estimates(
                {"x": scores}, func, reps=REPS, confidence_interval_size=CONFIDENCE,
                random_state=np.random.RandomState(SEED))
    finally:
        np.random.set_state(saved)
    low, high = np.asarray(intervals["x"], dtype=np.float64).reshape(2)
    return float(low), float(high)


def _column(values) -> np.ndarray:
    """Seeds of one task as rliable's (runs x tasks) matrix."""
    return np.asarray(values, dtype=np.float64).reshape(-1, 1)


def iqm(values: list[float]) -> Estimate:
    """Interquartile mean over seeds (rliable's ``aggregate_iqm``: the 25% trimmed mean, which
    drops ``floor(n / 4)`` seeds at each end, so it is the plain mean for n < 4), with its
    95% interval; no interval for one seed.

    Raises:
        ValueError: no values.
    """
    from rliable import metrics

    if not values:
        raise ValueError("iqm of no values")
    scores = _column(values)
    value = float(metrics.aggregate_iqm(scores))
    if len(values) < 2:
        return Estimate(value)
    return Estimate(value, *_bootstrap(scores, lambda x: np.array([metrics.aggregate_iqm(x)])))


def pairwise_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(x > y) + P(x = y) / 2 over all pairs of seeds of one task: the statistic of rliable's
    ``probability_of_improvement`` (its Mann-Whitney U over ``len(x) * len(y)``, 0.5 for equal
    arms), counted directly; it runs in each bootstrap resample, where scipy's test is 100x slower."""
    x, y = np.asarray(x, dtype=np.float64).ravel(), np.asarray(y, dtype=np.float64).ravel()
    above = (x[:, None] > y[None, :]).mean()
    ties = (x[:, None] == y[None, :]).mean()
    return float(above + ties / 2)


def probability_of_improvement(a: list[float], b: list[float]) -> Estimate:
    """P(a seed of A scores above a seed of B), ties counting half (rliable's
    ``probability_of_improvement``), with its 95% interval from rliable's bootstrap that resamples
    each arm's seeds independently (of ``pairwise_improvement``, the same statistic); no interval
    when either arm has one seed.

    Raises:
        ValueError: either arm has no values.
    """
    from rliable import metrics

    if not a or not b:
        raise ValueError("probability of improvement needs values in both arms")
    x, y = _column(a), _column(b)
    value = float(metrics.probability_of_improvement(x, y))
    if len(a) < 2 or len(b) < 2:
        return Estimate(value)
    return Estimate(value, *_bootstrap((x, y), pairwise_improvement))


def last_mean(evals: list[tuple[int, float]], step: int, last: int = 3) -> float | None:
    """Mean of the last ``last`` evaluations at or before ``step`` (fewer if there are fewer;
    None if there is none)."""
    before = [v for s, v in evals if s <= step][-last:]
    return float(np.mean(before)) if before else None
