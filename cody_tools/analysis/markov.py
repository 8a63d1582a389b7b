"""How Markov a latent space is, and how well it predicts its own future.

All metrics are computed on held-out episodes: the split is by episode, never by frame
(neighbouring frames are near-duplicates). Regressors are fitted on the other episodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import UsageError

MODELS = ("ridge", "mlp")
TEST_FRACTION = 0.3
BOOTSTRAP = 1000
_EPS = 1e-12
RIDGE_ALPHAS = tuple(10.0 ** k for k in range(-6, 4))


@dataclass
class Interval:
    """A figure with its 95% bootstrap interval over held-out episodes."""

    value: float
    low: float
    high: float

    def as_dict(self) -> dict[str, float]:
        return {"value": self.value, "low": self.low, "high": self.high}


# data layout
def split_episodes(episode_ids: np.ndarray, seed: int = 0,
                   test_fraction: float = TEST_FRACTION) -> tuple[np.ndarray, np.ndarray]:
    """Train and test episode ids: a seeded shuffle, at least one episode on each side."""
    eps = np.unique(episode_ids)
    if len(eps) < 2:
        raise UsageError(f"need at least 2 episodes to hold some out, got {len(eps)}")
    order = np.random.default_rng(seed).permutation(eps)
    n_test = min(max(1, int(round(test_fraction * len(eps)))), len(eps) - 1)
    return np.sort(order[n_test:]), np.sort(order[:n_test])


def transition_rows(episode_ids: np.ndarray, history: int = 0) -> np.ndarray:
    """Rows t with t+1 and t-history in the same episode (rows sorted by time within episodes)."""
    ep = np.asarray(episode_ids)
    t = np.arange(len(ep))
    ok = np.zeros(len(ep), dtype=bool)
    ok[:-1] = ep[1:] == ep[:-1]
    for k in range(1, history + 1):
        back = np.zeros(len(ep), dtype=bool)
        back[k:] = ep[k:] == ep[:-k]
        ok &= back
    return t[ok]


def design(z: np.ndarray, a: np.ndarray, rows: np.ndarray, history: int) -> np.ndarray:
    """Inputs [z_t, a_t, z_{t-1}, a_{t-1}, ..., z_{t-history}, a_{t-history}] for the given rows."""
    parts = []
    for k in range(history + 1):
        parts += [z[rows - k], a[rows - k]]
    return np.concatenate(parts, axis=1)


# regressors
def make_regressor(model: str, seed: int) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """``fit_predict(X_train, Y_train, X_test) -> Y_hat`` for ``ridge`` or ``mlp`` (standardised inputs)."""
    if model not in MODELS:
        raise UsageError(f"unknown model '{model}'; choose one of: {', '.join(MODELS)}")

    def fit_predict(xtr: np.ndarray, ytr: np.ndarray, xte: np.ndarray) -> np.ndarray:
        from sklearn.linear_model import RidgeCV
        from sklearn.neural_network import MLPRegressor
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        if model == "ridge":
            # the penalty is chosen by leave-one-out: a fixed one would swamp small errors
            est = RidgeCV(alphas=RIDGE_ALPHAS)
        else:
            est = MLPRegressor(hidden_layer_sizes=(128, 128), max_iter=200, early_stopping=True,
                               random_state=seed)
        pipe = make_pipeline(StandardScaler(), est)
        pipe.fit(xtr, ytr[:, 0] if ytr.shape[1] == 1 else ytr)
        return np.asarray(pipe.predict(xte)).reshape(len(xte), -1)

    return fit_predict


# errors and their bootstrap
def _varying_dims(y: np.ndarray) -> np.ndarray:
    return y.var(axis=0) > _EPS * max(1.0, float(np.abs(y).max(initial=0.0)) ** 2)


def normalised_error(y: np.ndarray, yhat: np.ndarray) -> float:
    """Mean over dimensions of MSE / variance of y; constant dimensions are left out (0 if all are)."""
    keep = _varying_dims(y)
    if not keep.any():
        return 0.0
    mse = ((y - yhat) ** 2).mean(axis=0)
    return float((mse[keep] / y.var(axis=0)[keep]).mean())


def _bootstrap(rows_ep: np.ndarray, stat: Callable[[np.ndarray], float], seed: int) -> tuple[float, float]:
    """95% percentile interval of ``stat(row_mask_indices)`` resampling held-out episodes."""
    eps = np.unique(rows_ep)
    groups = [np.flatnonzero(rows_ep == e) for e in eps]
    rng = np.random.default_rng(seed + 7919)
    values = []
    for _ in range(BOOTSTRAP):
        pick = rng.integers(0, len(groups), len(groups))
        values.append(stat(np.concatenate([groups[i] for i in pick])))
    lo, hi = np.percentile(values, [2.5, 97.5])
    return float(lo), float(hi)


@dataclass
class _Fit:
    y: np.ndarray        # held-out targets
    yhat: np.ndarray     # held-out predictions
    rows_ep: np.ndarray  # episode of each held-out row


def _fit_heldout(x: np.ndarray, y: np.ndarray, rows_ep: np.ndarray, train_eps: np.ndarray,
                 model: str, seed: int) -> _Fit:
    tr = np.isin(rows_ep, train_eps)
    yhat = make_regressor(model, seed)(x[tr], y[tr], x[~tr])
    return _Fit(y[~tr], yhat, rows_ep[~tr])


def _check(z: np.ndarray, a: np.ndarray, episode_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z, a, ep = np.asarray(z, dtype=np.float64), np.asarray(a, dtype=np.float64), np.asarray(episode_ids)
    if a.ndim == 1:
        a = a[:, None]
    if z.ndim != 2 or len(z) != len(a) or len(z) != len(ep):
        raise ValueError(f"z (N, d), a (N, k) and episode_ids (N,) must align; got {z.shape}, {a.shape}, {ep.shape}")
    return z, a, ep


def _prediction(z, a, ep, history: int, rows: np.ndarray, model: str, seed: int) -> _Fit:
    train_eps, _ = split_episodes(ep, seed)
    return _fit_heldout(design(z, a, rows, history), z[rows + 1], ep[rows], train_eps, model, seed)


def prediction_error(z: np.ndarray, a: np.ndarray, episode_ids: np.ndarray, *, model: str = "ridge",
                     seed: int = 0) -> float:
    """Held-out error of f(z_t, a_t) -> z_{t+1}, as MSE / Var(z_{t+1}) averaged over dimensions.

    0 is perfect; about 1 is no better than predicting the mean.
    """
    z, a, ep = _check(z, a, episode_ids)
    fit = _prediction(z, a, ep, 0, transition_rows(ep), model, seed)
    return normalised_error(fit.y, fit.yhat)


def _gap(e_hist: float, e_now: float) -> float:
    return 0.0 if e_now < 1e-9 else 1.0 - e_hist / e_now


def markov_gap(z: np.ndarray, a: np.ndarray, episode_ids: np.ndarray, *, history: int = 2,
               model: str = "ridge", seed: int = 0) -> float:
    """1 - E_hist / E_now: how much a regressor that also sees ``history`` past steps gains.

    Both regressors are fitted on the same transitions and split. About 0: the past adds
    nothing (Markov); towards 1: the past holds what the present lacks.
    """
    return markov_gap_interval(z, a, episode_ids, history=history, model=model, seed=seed).value


def prediction_error_interval(z, a, episode_ids, *, model: str = "ridge", seed: int = 0) -> Interval:
    """``prediction_error`` with its 95% bootstrap interval over held-out episodes."""
    z, a, ep = _check(z, a, episode_ids)
    fit = _prediction(z, a, ep, 0, transition_rows(ep), model, seed)
    return _error_interval(fit, seed)


def _error_interval(fit: _Fit, seed: int) -> Interval:
    stat = lambda i: normalised_error(fit.y[i], fit.yhat[i])  # noqa: E731
    return Interval(normalised_error(fit.y, fit.yhat), *_bootstrap(fit.rows_ep, stat, seed))


def markov_gap_interval(z, a, episode_ids, *, history: int = 2, model: str = "ridge", seed: int = 0) -> Interval:
    """``markov_gap`` with its 95% bootstrap interval over held-out episodes."""
    if history < 1:
        raise UsageError(f"history must be at least 1, got {history}")
    z, a, ep = _check(z, a, episode_ids)
    rows = transition_rows(ep, history)
    now = _prediction(z, a, ep, 0, rows, model, seed)
    hist = _prediction(z, a, ep, history, rows, model, seed)

    def stat(i: np.ndarray) -> float:
        return _gap(normalised_error(hist.y[i], hist.yhat[i]), normalised_error(now.y[i], now.yhat[i]))

    value = _gap(normalised_error(hist.y, hist.yhat), normalised_error(now.y, now.yhat))
    return Interval(value, *_bootstrap(now.rows_ep, stat, seed))


def r2(y: np.ndarray, yhat: np.ndarray) -> float:
    """R^2 averaged over the varying dimensions of y (1 - normalised error)."""
    return 1.0 - normalised_error(y, yhat)


def state_probe_intervals(z: np.ndarray, states: dict[str, np.ndarray], episode_ids: np.ndarray,
                          seed: int = 0) -> dict[str, Interval]:
    """``state_probe`` with 95% bootstrap intervals."""
    z = np.asarray(z, dtype=np.float64)
    ep = np.asarray(episode_ids)
    train_eps, _ = split_episodes(ep, seed)
    targets = {k: np.asarray(v, dtype=np.float64).reshape(len(z), -1) for k, v in states.items()}
    if "qpos" in targets and "qvel" in targets:
        targets["both"] = np.concatenate([targets["qpos"], targets["qvel"]], axis=1)
    out = {}
    for name, y in targets.items():
        fit = _fit_heldout(z, y, ep, train_eps, "ridge", seed)
        stat = lambda i, f=fit: r2(f.y[i], f.yhat[i])  # noqa: E731
        out[name] = Interval(r2(fit.y, fit.yhat), *_bootstrap(fit.rows_ep, stat, seed))
    return out


def state_probe(z: np.ndarray, states: dict[str, np.ndarray], episode_ids: np.ndarray,
                seed: int = 0) -> dict[str, float]:
    """Held-out R^2 of a ridge regression from z to the physics state.

    Args:
        z: latents (N, d).
        states: {"qpos": (N, nq), "qvel": (N, nv)}; with both, "both" (their concatenation) is added.
        episode_ids: (N,) episode of each row.

    Returns:
        {"qpos": R^2, "qvel": R^2, "both": R^2} (R^2 averaged over state dimensions).
    """
    return {k: v.value for k, v in state_probe_intervals(z, states, episode_ids, seed).items()}


def own_model_error_interval(z: np.ndarray, zhat_next: np.ndarray, episode_ids: np.ndarray,
                             seed: int = 0) -> Interval:
    """Normalised error of a checkpoint's own transition model on the held-out transitions.

    Args:
        z: latents (N, d) in time order within episodes.
        zhat_next: the model's prediction g(z_t, psi(a_t)) for every row (N, d).
        episode_ids: (N,).
    """
    ep = np.asarray(episode_ids)
    _, test_eps = split_episodes(ep, seed)
    rows = transition_rows(ep)
    rows = rows[np.isin(ep[rows], test_eps)]
    fit = _Fit(np.asarray(z, dtype=np.float64)[rows + 1], np.asarray(zhat_next, dtype=np.float64)[rows], ep[rows])
    return _error_interval(fit, seed)
