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
TEST_FRACTION = 1 / 3
MIN_INTERVAL_EPISODES = 5   # fewer held-out episodes: no interval, the estimate alone
BOOTSTRAP = 1000
_EPS = 1e-12
RIDGE_ALPHAS = tuple(10.0 ** k for k in range(-6, 4))
CV_FOLDS = 5                # grouped folds (by episode) that choose the ridge penalty
MLP_EPOCHS, MLP_PATIENCE = 200, 10
MLP_VALIDATION = 0.2        # share of the training episodes that early-stops the MLP


@dataclass
class Interval:
    """A figure, its 95% bootstrap interval over held-out episodes, and how many there were.

    ``low``, ``high`` and ``median`` (of the bootstrap) are None with fewer than
    ``MIN_INTERVAL_EPISODES`` held-out episodes: resampling 2 or 3 episodes gives back their own
    values, not an interval. A percentile interval need not contain ``value``.
    """

    value: float
    low: float | None
    high: float | None
    episodes: int = 0
    median: float | None = None

    def as_dict(self) -> dict[str, float | int | None]:
        return {"value": self.value, "low": self.low, "high": self.high, "median": self.median,
                "episodes": self.episodes}


def episodes_for(heldout: int, test_fraction: float = TEST_FRACTION) -> int:
    """The fewest episodes whose split holds out at least ``heldout`` of them."""
    n = 2
    while min(max(1, int(round(test_fraction * n))), n - 2) < heldout:
        n += 1
    return n


# data layout
def split_episodes(episode_ids: np.ndarray, seed: int = 0,
                   test_fraction: float = TEST_FRACTION) -> tuple[np.ndarray, np.ndarray]:
    """Train and test episode ids: a seeded shuffle, at least one test episode and two training
    episodes (the regressors' penalties are chosen by cross-validation over training episodes)."""
    eps = np.unique(episode_ids)
    if len(eps) < 3:
        raise UsageError(f"need at least 3 episodes (2 to fit on, 1 to hold out), got {len(eps)}")
    order = np.random.default_rng(seed).permutation(eps)
    n_test = min(max(1, int(round(test_fraction * len(eps)))), len(eps) - 2)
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
def make_regressor(model: str, seed: int) -> Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """``fit_predict(X_train, Y_train, groups, X_test) -> Y_hat`` for ``ridge`` or ``mlp``.

    Inputs and targets are standardised on the training rows. Whatever is tuned is tuned by
    episode (``groups``: the episode of each training row), never by frame, since neighbouring
    frames are near-duplicates: ridge picks its penalty by grouped K-fold cross-validation over
    the training episodes; the MLP early-stops on whole training episodes held out from its fit.
    """
    if model not in MODELS:
        raise UsageError(f"unknown model '{model}'; choose one of: {', '.join(MODELS)}")

    def fit_predict(xtr: np.ndarray, ytr: np.ndarray, groups: np.ndarray, xte: np.ndarray) -> np.ndarray:
        ymean, ystd = ytr.mean(axis=0), ytr.std(axis=0)
        ystd = np.where(ystd > _EPS, ystd, 1.0)
        fit = ridge_grouped if model == "ridge" else mlp_grouped
        predict = fit(xtr, (ytr - ymean) / ystd, np.asarray(groups), seed)
        return predict(xte) * ystd + ymean

    return fit_predict


def ridge_grouped(x: np.ndarray, y: np.ndarray, groups: np.ndarray, seed: int = 0):
    """Ridge on standardised inputs, its penalty chosen from ``RIDGE_ALPHAS`` by grouped K-fold
    (mean squared error over held-out groups). Returns ``predict``; ``predict.alpha`` is the penalty."""
    from sklearn.linear_model import Ridge
    from sklearn.model_selection import GridSearchCV, GroupKFold
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    folds = min(CV_FOLDS, len(np.unique(groups)))
    if folds < 2:
        raise UsageError("need at least 2 training episodes to choose the penalty by episode")
    search = GridSearchCV(make_pipeline(StandardScaler(), Ridge()), {"ridge__alpha": list(RIDGE_ALPHAS)},
                          cv=GroupKFold(n_splits=folds), scoring="neg_mean_squared_error")
    search.fit(x, y, groups=groups)

    def predict(xte: np.ndarray) -> np.ndarray:
        return np.asarray(search.predict(xte)).reshape(len(xte), -1)

    predict.alpha = search.best_params_["ridge__alpha"]
    return predict


def mlp_grouped(x: np.ndarray, y: np.ndarray, groups: np.ndarray, seed: int = 0):
    """A (128, 128) MLP trained epoch by epoch, stopped where its error on held-out training
    episodes (``MLP_VALIDATION`` of them, at least one) stopped falling; the best epoch's weights."""
    from sklearn.neural_network import MLPRegressor
    from sklearn.preprocessing import StandardScaler

    eps = np.unique(groups)
    if len(eps) < 2:
        raise UsageError("need at least 2 training episodes to early-stop on whole episodes")
    rng = np.random.default_rng(seed + 1)
    val = np.isin(groups, rng.choice(eps, max(1, int(round(MLP_VALIDATION * len(eps)))), replace=False))
    scale = StandardScaler().fit(x[~val])
    xt, xv, yt, yv = scale.transform(x[~val]), scale.transform(x[val]), y[~val], y[val]
    net = MLPRegressor(hidden_layer_sizes=(128, 128), random_state=seed)
    best, best_weights, waited = np.inf, None, 0
    for _ in range(MLP_EPOCHS):
        net.partial_fit(xt, yt[:, 0] if yt.shape[1] == 1 else yt)
        loss = float(((net.predict(xv).reshape(len(xv), -1) - yv) ** 2).mean())
        if loss < best:
            best, waited = loss, 0
            best_weights = ([w.copy() for w in net.coefs_], [b.copy() for b in net.intercepts_])
        else:
            waited += 1
            if waited >= MLP_PATIENCE:
                break
    net.coefs_, net.intercepts_ = best_weights

    def predict(xte: np.ndarray) -> np.ndarray:
        return np.asarray(net.predict(scale.transform(xte))).reshape(len(xte), -1)

    return predict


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


def _bootstrap(rows_ep: np.ndarray, stat: Callable[[np.ndarray], float], value: float, seed: int) -> Interval:
    """``value`` with the 95% percentile interval and median of ``stat(rows)`` over resampled
    held-out episodes; no interval with fewer than ``MIN_INTERVAL_EPISODES`` of them."""
    eps = np.unique(rows_ep)
    if len(eps) < MIN_INTERVAL_EPISODES:
        return Interval(value, None, None, len(eps))
    groups = [np.flatnonzero(rows_ep == e) for e in eps]
    rng = np.random.default_rng(seed + 7919)
    values = []
    for _ in range(BOOTSTRAP):
        pick = rng.integers(0, len(groups), len(groups))
        values.append(stat(np.concatenate([groups[i] for i in pick])))
    lo, med, hi = np.percentile(values, [2.5, 50, 97.5])
    return Interval(value, float(lo), float(hi), len(eps), float(med))


@dataclass
class _Fit:
    y: np.ndarray        # held-out targets
    yhat: np.ndarray     # held-out predictions
    rows_ep: np.ndarray  # episode of each held-out row


def _fit_heldout(x: np.ndarray, y: np.ndarray, rows_ep: np.ndarray, train_eps: np.ndarray,
                 model: str, seed: int) -> _Fit:
    tr = np.isin(rows_ep, train_eps)
    yhat = make_regressor(model, seed)(x[tr], y[tr], rows_ep[tr], x[~tr])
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
    return _bootstrap(fit.rows_ep, stat, normalised_error(fit.y, fit.yhat), seed)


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
    return _bootstrap(now.rows_ep, stat, value, seed)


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
        out[name] = _bootstrap(fit.rows_ep, stat, r2(fit.y, fit.yhat), seed)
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
