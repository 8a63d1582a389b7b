"""Held-out residuals summed per episode, and the bootstrap over episodes built on them.

Every figure of `cody markov` is a function of sums over held-out rows. Keeping those sums per
held-out episode turns a bootstrap resample of episodes into a weight vector (how often each
episode was drawn): the figure of a resample is a weighted sum, and a paired comparison of two
encoders applies the same weights to both.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

MIN_INTERVAL_EPISODES = 5   # fewer held-out episodes: no interval, the estimate alone
BOOTSTRAP = 1000
VARIANCE_FLOOR = 1e-6       # residual variances below this (in units of a target's variance) count as 0
_CHUNK_VALUES = 2 ** 21     # covariance numbers (16 MB of float64) per chunk of bootstrap resamples
_EPS = 1e-12


@dataclass
class Interval:
    """A figure, its 95% bootstrap interval over held-out episodes, and how many there were.

    ``low``, ``high`` and ``median`` (of the bootstrap) are None with fewer than
    ``MIN_INTERVAL_EPISODES`` held-out episodes: resampling 2 or 3 episodes gives back their own
    values, not an interval. A percentile interval need not contain ``value``. With several
    episode splits, ``value`` is the mean over splits, the interval pools every split's
    resamples, and ``split_sd`` is the standard deviation of the splits' values.
    """

    value: float
    low: float | None
    high: float | None
    episodes: int = 0
    median: float | None = None
    splits: int = 1
    split_sd: float | None = None

    def as_dict(self) -> dict[str, float | int | None]:
        return {"value": self.value, "low": self.low, "high": self.high, "median": self.median,
                "episodes": self.episodes, "splits": self.splits, "split_sd": self.split_sd}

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


def resample_weights(n_episodes: int, seed: int, draws: int = BOOTSTRAP) -> np.ndarray | None:
    """(draws, n_episodes) counts of each episode in bootstrap resamples; None with fewer than
    ``MIN_INTERVAL_EPISODES`` episodes (then no interval is given)."""
    if n_episodes < MIN_INTERVAL_EPISODES:
        return None
    rng = np.random.default_rng(seed + 7919)
    picks = rng.integers(0, n_episodes, (draws, n_episodes))
    return np.stack([np.bincount(p, minlength=n_episodes) for p in picks]).astype(np.float64)


Statistic = Callable[[np.ndarray], Any]   # episode weights (E,) -> float, (B, E) -> (B,) array


@dataclass
class Split:
    """One episode split: its held-out episodes and the bootstrap weights shared by every figure."""

    heldout: np.ndarray
    weights: np.ndarray | None

    def value(self, stat: Statistic) -> float:
        return stat(np.ones(len(self.heldout)))

    def draws(self, stat: Statistic) -> np.ndarray:
        return np.array([]) if self.weights is None else np.asarray(stat(self.weights), dtype=np.float64)


def pooled(splits: list[Split], stats: list[Statistic]) -> Interval:
    """A figure over splits: ``stats[i]`` computes it on ``splits[i]``. The value is the mean of
    the splits' values, the interval the 2.5 and 97.5 percentiles of all splits' resamples."""
    values = np.array([s.value(f) for s, f in zip(splits, stats)])
    sd = float(values.std(ddof=1)) if len(values) > 1 else None
    episodes = len(splits[0].heldout)
    if splits[0].weights is None:
        return Interval(float(values.mean()), None, None, episodes, None, len(values), sd)
    draws = np.concatenate([s.draws(f) for s, f in zip(splits, stats)])
    lo, med, hi = np.percentile(draws, [2.5, 50, 97.5])
    return Interval(float(values.mean()), float(lo), float(hi), episodes, float(med), len(values), sd)


def difference(a: list[Statistic], b: list[Statistic]) -> list[Statistic]:
    """Per split, the statistic of a - b: evaluated on the same weights, a paired comparison."""
    return [lambda w, fa=fa, fb=fb: fa(w) - fb(w) for fa, fb in zip(a, b)]
