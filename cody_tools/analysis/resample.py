"""Held-out residuals summed per episode, and the intervals over episodes built on them.

Every figure of `cody markov` is a function of sums over held-out rows. Keeping those sums per
held-out episode turns any subset or reweighting of episodes into a weight vector: the figure of
a leave-one-episode-out jackknife is a weighted sum, and a paired comparison of two encoders
applies the same weights to both.

The episodes are cross-fitted: a partition into ``FOLDS`` folds, each fold's figures computed
with regressors fitted on the other folds, so every episode is held out exactly once. A figure of
a partition is the episode-weighted mean of its folds' figures; with several partitions (``--splits``)
the figure is the mean over partitions, and its interval is a jackknife over episodes of that mean
(docs/metrics.md, "Intervals"): an interval for the figure these regressors give on the
distribution the episodes were drawn from, the fits held fixed.

A figure that is a mean over episodes (``MEAN_FIGURES``) can instead be their trimmed mean
(``trim``: the share of episodes dropped at each end) with the Tukey-McLaughlin interval: the
MLP's per-episode values have a few episodes far off, and no interval for their plain mean covers
at 50 episodes (a sample without the far-off episode looks like any other), while the trimmed
mean's interval does (scripts/interval_coverage.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .markov_config import MAX_TRIM, TRIM  # noqa: F401 (the default trim of a mean figure; re-exported)

FOLDS = 3                   # cross-fitting folds: each fold's regressors see the other two thirds of the episodes
MIN_INTERVAL_EPISODES = 20  # fewer episodes: no interval (docs/metrics.md: the coverage measured below that)
CONFIDENCE = 0.95
VARIANCE_FLOOR = 1e-6       # residual variances below this (in units of a target's variance) count as 0
_CHUNK_VALUES = 2 ** 21     # covariance numbers (16 MB of float64) per chunk of weight vectors
_EPS = 1e-12


@dataclass
class Interval:
    """A figure, its 95% interval over episodes, and what the interval is over.

    The interval is the estimate plus or minus Student's t quantile (``episodes`` - 1 degrees of
    freedom) times the jackknife standard error over episodes; for a figure that is a mean over
    equally long episodes this is the t interval of the per-episode values. ``low`` and ``high``
    are None with fewer than ``MIN_INTERVAL_EPISODES`` episodes. With several partitions
    (``splits``), ``value`` is the mean over them and ``split_sd`` their standard deviation (what
    re-fitting on another partition moves; not part of the interval). ``episode_values`` are the
    jackknife pseudo-values, one per episode (an episode's own value for a mean), in episode order.
    With ``trim`` > 0 (mean figures only), ``value`` is the trimmed mean of those values, the
    interval the Tukey-McLaughlin one (the winsorized standard error, n - 2k - 1 degrees of
    freedom for k episodes dropped at each end), and ``mean`` their plain mean.
    """

    value: float
    low: float | None
    high: float | None
    episodes: int = 0
    splits: int = 1
    split_sd: float | None = None
    se: float | None = None
    episode_values: list[float] | None = None
    trim: float = 0.0
    mean: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "low": self.low, "high": self.high, "se": self.se,
                "episodes": self.episodes, "splits": self.splits, "split_sd": self.split_sd,
                "trim": self.trim, "mean": self.mean, "episode_values": self.episode_values}

    @property
    def separated(self) -> bool | None:
        """Whether the interval excludes 0 (None without an interval)."""
        if self.low is None or self.high is None:
            return None
        return self.low > 0 or self.high < 0


@dataclass
class Residuals:
    """Held-out targets y and predictions of one fit, in units of the targets' training-row
    standard deviations, summed per held-out episode (``episodes`` in a fixed order)."""

    count: np.ndarray    # (E,) rows per episode
    sse: np.ndarray      # (E, d) sum of squared residuals
    sum_y: np.ndarray    # (E, d) sum of targets
    sum_yy: np.ndarray   # (E, d) sum of squared targets
    moment: np.ndarray | None   # (E, d, d) sum of r r^T (residual second moments), None if not asked for
    _logdets: dict = field(default_factory=dict, repr=False, compare=False)   # recent logdet results

    @classmethod
    def of(cls, y: np.ndarray, yhat: np.ndarray, rows_ep: np.ndarray, episodes: np.ndarray,
           mean: np.ndarray, std: np.ndarray, *, moments: bool = True) -> "Residuals":
        """Sum the standardised residuals (y - yhat) / std and targets (y - mean) / std per episode;
        ``moments=False`` skips the (E, d, d) second moments (then ``logdet`` is refused)."""
        ys, rs = (y - mean) / std, (y - yhat) / std
        index = np.searchsorted(episodes, rows_ep)
        if not np.array_equal(episodes[index], rows_ep):
            raise ValueError("every row's episode must be one of the held-out episodes")
        def per_ep(v: np.ndarray) -> np.ndarray:
            out = np.zeros((len(episodes),) + v.shape[1:])
            np.add.at(out, index, v)
            return out
        moment = _episode_moments(rs, index, len(episodes)) if moments else None
        return cls(per_ep(np.ones(len(y))), per_ep(rs ** 2), per_ep(ys), per_ep(ys ** 2), moment)

    # every figure takes episode weights w: (E,) for one resample, (B, E) for B of them
    def mse(self, w: np.ndarray) -> np.ndarray | float:
        """Mean over target dimensions of the mean squared standardised residual."""
        w2 = np.atleast_2d(w)
        out = np.zeros(len(w2)) if self.sse.shape[1] == 0 else (w2 @ self.sse).mean(axis=1) / (w2 @ self.count)
        return _shaped(out, w)

    def normalised(self, w: np.ndarray, dims: slice | None = None) -> np.ndarray | float:
        """Mean over the varying target dimensions of MSE / variance of the (resampled) held-out
        targets; 0 when no dimension varies (a constant latent is perfectly predictable)."""
        dims = dims or slice(None)
        w2 = np.atleast_2d(w)
        n = (w2 @ self.count)[:, None]
        var = w2 @ self.sum_yy[:, dims] / n - (w2 @ self.sum_y[:, dims] / n) ** 2
        keep = var > _EPS
        ratio = np.where(keep, (w2 @ self.sse[:, dims]) / n / np.where(keep, var, 1.0), 0.0)
        out = np.where(keep.any(axis=1), ratio.sum(axis=1) / np.maximum(keep.sum(axis=1), 1), 0.0)
        return _shaped(out, w)

    def logdet(self, w: np.ndarray, floor: float = VARIANCE_FLOOR) -> np.ndarray | float:
        """log det of the residual second-moment matrix, its eigenvalues floored at ``floor``.

        The resamples are taken a chunk at a time (at most ``_CHUNK_VALUES`` numbers of
        covariance in memory, not B x d x d), and the last few weight stacks' results are kept:
        a paired difference asks again for what the encoder's own row computed.
        """
        if self.moment is None:
            raise ValueError("these residuals were summed without their second moments (moments=False)")
        w2 = np.atleast_2d(np.asarray(w, dtype=np.float64))
        key = (w2.shape, floor, w2.tobytes())
        if key not in self._logdets:
            if len(self._logdets) >= 4:
                self._logdets.clear()
            self._logdets[key] = self._logdet(w2, floor)
        return _shaped(self._logdets[key].copy(), w)

    def _logdet(self, w2: np.ndarray, floor: float) -> np.ndarray:
        d = self.moment.shape[1]
        if d == 0:
            return np.zeros(len(w2))
        out, flat = np.empty(len(w2)), self.moment.reshape(len(self.moment), d * d)
        step = max(1, _CHUNK_VALUES // (d * d))
        for i in range(0, len(w2), step):
            w = w2[i:i + step]
            cov = w @ flat
            cov /= (w @ self.count)[:, None]
            cov = cov.reshape(len(w), d, d)
            out[i:i + step] = np.log(np.maximum(np.linalg.eigvalsh(cov), floor)).sum(axis=1)
        return out


def _episode_moments(rs: np.ndarray, index: np.ndarray, episodes: int) -> np.ndarray:
    """(episodes, d, d): each episode's sum of r r^T over its rows, one matrix product per
    episode (never a (rows, d, d) stack of outer products)."""
    out = np.zeros((episodes, rs.shape[1], rs.shape[1]))
    order = np.argsort(index, kind="stable")
    bounds = np.searchsorted(index[order], np.arange(episodes + 1))
    for e in range(episodes):
        r = rs[order[bounds[e]:bounds[e + 1]]]
        out[e] = r.T @ r
    return out


def _shaped(values: np.ndarray, w: np.ndarray) -> np.ndarray | float:
    """A float for one weight vector, an array for a (B, E) stack."""
    return float(values[0]) if np.ndim(w) == 1 else values


def partition_episodes(episode_ids: np.ndarray, seed: int = 0, folds: int = FOLDS) -> list[np.ndarray]:
    """The held-out episodes of each fold: a seeded shuffle of the episode ids cut into ``folds``
    near-equal parts (each sorted), so that every episode is held out exactly once."""
    eps = np.unique(episode_ids)
    order = np.random.default_rng(seed).permutation(eps)
    return [np.sort(part) for part in np.array_split(order, min(folds, len(eps)))]


Statistic = Callable[[np.ndarray], Any]   # episode weights (E,) -> float, (B, E) -> (B,) array


def t_quantile(df: int, confidence: float = CONFIDENCE) -> float:
    """The two-sided Student's t quantile of ``confidence`` with ``df`` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(0.5 + confidence / 2, df))


def _partition_values(folds: list[np.ndarray], stats: list[Statistic], order: np.ndarray) -> tuple[float, np.ndarray]:
    """A partition's figure (its folds' figures weighted by their episode counts) and the same
    figure with each episode left out, in the order of ``order`` (all episode ids, sorted)."""
    sizes = np.array([len(h) for h in folds], dtype=np.float64)
    vals = np.array([float(f(np.ones(len(h)))) for h, f in zip(folds, stats)])
    total, n = float(sizes @ vals), float(sizes.sum())
    loo = np.empty(len(order))
    for k, (h, f) in enumerate(zip(folds, stats)):
        rest = total - sizes[k] * vals[k]
        drop = np.asarray(f(1.0 - np.eye(len(h))), dtype=np.float64) if len(h) > 1 else np.zeros(1)
        loo[np.searchsorted(order, h)] = (rest + (sizes[k] - 1) * drop) / (n - 1)
    return total / n, loo


def combined(partitions: list[list[np.ndarray]], stats: list[list[Statistic]], trim: float = 0.0) -> Interval:
    """A figure over partitions: ``stats[p][k]`` computes it on fold k of partition p (weights
    over that fold's held-out episodes). The value is the mean over partitions; the interval the
    value +- t x the jackknife standard error of that mean, leaving out one episode at a time
    (from every partition at once: each holds every episode once). With ``trim`` > 0 (for a
    figure that is a mean over episodes), the value and interval are those of the trimmed mean
    of the episodes' values (``trimmed_t``)."""
    order = np.sort(np.concatenate(partitions[0]))
    full, loo = zip(*(_partition_values(f, s, order) for f, s in zip(partitions, stats)))
    value, drop = float(np.mean(full)), np.mean(np.stack(loo), axis=0)
    n = len(order)
    se = float(np.sqrt((n - 1) / n * ((drop - drop.mean()) ** 2).sum())) if n > 1 else None
    pseudo = n * value - (n - 1) * drop
    rounded = [round(float(v), 6) for v in pseudo]
    if trim > 0:   # each partition's own trimmed figure gives the spread over partitions
        full = [trimmed_t(n * f - (n - 1) * d, trim)[0] for f, d in zip(full, loo)]
        mean, (value, se, df) = value, trimmed_t(pseudo, trim)
    else:
        mean, df = None, n - 1
    sd = float(np.std(full, ddof=1)) if len(full) > 1 else None
    if n < MIN_INTERVAL_EPISODES or se is None:
        return Interval(value, None, None, n, len(full), sd, se, rounded, trim, mean)
    half = t_quantile(df) * se
    return Interval(value, value - half, value + half, n, len(full), sd, se, rounded, trim, mean)


def trimmed_count(n: int, trim: float) -> int:
    """How many of ``n`` values a trimmed mean drops at each end: floor(trim x n)."""
    return int(np.floor(trim * n))


def trimmed_t(values: np.ndarray, trim: float) -> tuple[Any, Any, int]:
    """The trimmed mean of ``values`` (k = floor(trim x n) dropped at each end), its
    Tukey-McLaughlin standard error (the sd of the values winsorized at those k, over
    (1 - 2 trim) sqrt(n)) and its degrees of freedom n - 2k - 1; se None below 2 values kept.
    Floats for a vector; arrays for a (B, n) stack (one sample per row)."""
    x = np.sort(np.asarray(values, dtype=np.float64), axis=-1)
    n = x.shape[-1]
    k = trimmed_count(n, trim)
    if n - 2 * k < 2:
        return np.median(x, axis=-1)[()], None, 0
    wins = np.clip(x, x[..., k:k + 1], x[..., n - k - 1:n - k])
    se = wins.std(axis=-1, ddof=1) / ((1 - 2 * trim) * np.sqrt(n))
    return x[..., k:n - k].mean(axis=-1)[()], se[()], n - 2 * k - 1


def difference(a: list[Statistic], b: list[Statistic]) -> list[Statistic]:
    """Per fold, the statistic of a - b: evaluated on the same weights, a paired comparison."""
    return [lambda w, fa=fa, fb=fb: fa(w) - fb(w) for fa, fb in zip(a, b)]


# figures that are means over equally long episodes: their jackknife pseudo-values are the
# episodes' own values, so the coverage of their interval can be simulated on those values
MEAN_FIGURES = ("next_state_error", "explained", "history_gain_h")


def is_mean_figure(key: str) -> bool:
    """Whether a figure of `cody markov` is a mean of per-episode values (see MEAN_FIGURES)."""
    return key in MEAN_FIGURES[:2] or key.startswith(MEAN_FIGURES[2])


def population_trimmed_mean(values: np.ndarray, trim: float) -> float:
    """The trimmed mean of the distribution that puts equal mass on each of ``values``: the mean
    of its middle 1 - 2 ``trim`` of mass (a value straddling a cut counts in part)."""
    x = np.sort(np.asarray(values, dtype=np.float64))
    upper = np.arange(1, len(x) + 1) / len(x)
    kept = np.clip(np.minimum(upper, 1 - trim) - np.maximum(upper - 1 / len(x), trim), 0, None)
    return float(kept @ x / kept.sum())


def t_coverage(values: np.ndarray, n: int, trials: int = 4000, seed: int = 0,
               confidence: float = CONFIDENCE, trim: float = 0.0) -> float:
    """How often the t interval of the mean of ``n`` values drawn (with replacement) from
    ``values`` contains the mean of ``values``: the interval's real coverage if the episodes
    came from the distribution those values make up. With ``trim`` > 0, the same for the
    trimmed mean's interval (``trimmed_t``) and the distribution's trimmed mean."""
    x = np.asarray(values, dtype=np.float64)
    draws = x[np.random.default_rng(seed).integers(0, len(x), (trials, n))]
    if trim <= 0:
        mean, half = draws.mean(axis=1), t_quantile(n - 1, confidence) * draws.std(axis=1, ddof=1) / np.sqrt(n)
        return float(np.mean(np.abs(mean - x.mean()) <= half))
    est, se, df = trimmed_t(draws, trim)
    half = t_quantile(df, confidence) * se
    return float(np.mean(np.abs(est - population_trimmed_mean(x, trim)) <= half + _EPS))
