"""How Markov a latent space is, measured so that encoders can be compared fairly.

Every figure is computed on held-out episodes, cross-fitted: the episodes are cut into three
folds (by episode, never by frame: neighbouring frames are near-duplicates), and each fold is
measured with regressors fitted on the other two, so every episode is held out once.
Two families (docs/metrics.md has one formula for each):

- state-anchored: every encoder predicts the same target, the next physics state and the
  reward, from (z_t, a_t) and from a history of them. The error says how much of the next state
  the latent leaves out, the history gain how much the past adds to it (non-Markov).
- self-prediction: each encoder predicts its own next latent. The Gaussian conditional mutual
  information of z_{t+1} and the past given (z_t, a_t) adds up over dimensions, so appended
  dimensions that nothing predicts cannot dilute it, unlike the ratio of errors.

A latent wider than ``MAX_LATENT_DIMS`` is measured as its leading principal components, fitted
on each fold's training episodes (never the held-out ones): the regressors' cost grows with the
cube of their input width and the self CMI needs many more held-out rows than dimensions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import UsageError
from .markov_config import HISTORIES  # the default history lengths: an option of `cody markov`
from .regress import MODELS, check_model, fit_predict_cv
from .resample import (FOLDS, MAX_TRIM, MIN_INTERVAL_EPISODES, TRIM, Interval, Residuals, Statistic, combined,
                       difference, is_mean_figure, partition_episodes)

ORACLE, ACTIONS_ONLY = "true state s_t (oracle)", "actions only (no latent)"
MAX_LATENT_DIMS = 256   # wider latents: their leading principal components (docs/performance.md has the costs)
_EPS = 1e-12


# data layout
def split_episodes(episode_ids: np.ndarray, seed: int = 0, fold: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Train and test episode ids of one fold of the seeded partition (``partition_episodes``).

    Raises:
        UsageError: fewer than 3 episodes (each fold needs two to fit on, the penalties being
            chosen by cross-validation over training episodes, and one to hold out).
    """
    eps = np.unique(episode_ids)
    if len(eps) < FOLDS:
        raise UsageError(f"need at least {FOLDS} episodes (2 to fit on, 1 to hold out), got {len(eps)}")
    test = partition_episodes(eps, seed)[fold]
    return np.setdiff1d(eps, test), test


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


def check_histories(histories: tuple[int, ...] | list[int], episode_ids: np.ndarray) -> tuple[int, ...]:
    """Sorted distinct histories, each at least 1 and short enough to leave transitions in the
    shortest episode; UsageError naming the bad value otherwise."""
    hs = tuple(sorted(set(int(h) for h in histories)))
    if not hs:
        raise UsageError("give at least one history length (e.g. --history 1,2,4)")
    if hs[0] < 1:
        raise UsageError(f"--history {hs[0]}: a history must be at least 1 step")
    shortest = int(np.bincount(np.unique(np.asarray(episode_ids), return_inverse=True)[1]).min())
    if hs[-1] > shortest - 2:
        raise UsageError(f"--history {hs[-1]}: longer than the shortest episode allows ({shortest} steps); "
                         f"allowed: 1 to {max(1, shortest - 2)}")
    return hs


@dataclass
class MarkovData:
    """What every encoder is measured on: one set of rollouts, rows in time order within episodes.

    Args:
        actions: (N, k) a_t.
        episodes: (N,) episode of each row.
        state: (N, m) the physics state s_t as the pixels show it (positions first, then
            velocities), or None (then no state-anchored figures and no probes).
        reward: (N,) the reward that followed a_t (part of the next-state target), or None.
        position_dims: how many leading columns of ``state`` are positions.
    """

    actions: np.ndarray
    episodes: np.ndarray
    state: np.ndarray | None = None
    reward: np.ndarray | None = None
    position_dims: int = 0

    def next_state_target(self) -> np.ndarray:
        """Row t's target: [s_{t+1}, r_t] (rows at an episode's end are never used)."""
        nxt = np.roll(self.state, -1, axis=0)
        parts = [nxt] + ([] if self.reward is None else [np.asarray(self.reward, dtype=np.float64)[:, None]])
        return np.concatenate(parts, axis=1)


def _aligned(z: np.ndarray, data: MarkovData) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64).reshape(len(z), -1)
    if len(z) != len(data.episodes) or len(data.actions) != len(data.episodes):
        raise ValueError(f"z (N, d), a (N, k) and episode_ids (N,) must align; got {z.shape}, "
                         f"{np.shape(data.actions)}, {np.shape(data.episodes)}")
    return z


def _varying(y: np.ndarray) -> np.ndarray:
    return y.var(axis=0) > _EPS * max(1.0, float(np.abs(y).max(initial=0.0)) ** 2)


@dataclass
class _Fit:
    """One regressor's held-out predictions and its per-target error on held-out training episodes."""

    yhat: np.ndarray
    validation: np.ndarray


@dataclass
class _Fitter:
    """Fits regressors on one fold's training episodes and keeps held-out residuals."""

    data: MarkovData
    train_eps: np.ndarray
    test_eps: np.ndarray
    model: str
    seed: int

    def _train(self, rows: np.ndarray) -> np.ndarray:
        return np.isin(self.data.episodes[rows], self.train_eps)

    def fit(self, x: np.ndarray, y: np.ndarray, rows: np.ndarray) -> _Fit:
        tr = self._train(rows)
        yhat, validation = fit_predict_cv(self.model, self.seed, x[tr], y[tr], self.data.episodes[rows][tr], x[~tr])
        return _Fit(yhat, validation)

    def residuals(self, y: np.ndarray, yhat: np.ndarray, rows: np.ndarray, moments: bool = False) -> Residuals:
        """Residuals of held-out predictions ``yhat`` (made for the test rows of ``rows``), with
        their per-episode second moments when ``moments`` (what a log-determinant needs)."""
        tr = self._train(rows)
        mean, std = y[tr].mean(axis=0), y[tr].std(axis=0)
        ep = self.data.episodes[rows][~tr]
        return Residuals.of(y[~tr], yhat, ep, self.test_eps, mean, np.where(std > _EPS, std, 1.0), moments=moments)

    def history_pair(self, z: np.ndarray, y: np.ndarray, rows: np.ndarray, hs: tuple[int, ...],
                     moments: bool = False) -> tuple[Residuals, dict[int, Residuals]]:
        """Residuals of the present-only regressor and of each history regressor.

        The history regressor of a target is the one fitted on (z_t, a_t, ..., z_{t-h}, a_{t-h})
        where that beat the present-only one on held-out training episodes, and the present-only
        one elsewhere (nested: where the past does not help, adding it cannot hurt the test
        error either, so dimensions nothing predicts add exactly 0 to every gain).
        """
        a = self.data.actions
        now = self.fit(design(z, a, rows, 0), y, rows)
        hist = {}
        for h in hs:
            full = self.fit(design(z, a, rows, h), y, rows)
            use = full.validation < now.validation
            hist[h] = self.residuals(y, np.where(use[None, :], full.yhat, now.yhat), rows, moments)
        return self.residuals(y, now.yhat, rows, moments), hist


def _state_statistics(fit: _Fitter, z: np.ndarray, rows: np.ndarray, hs: tuple[int, ...]) -> dict[str, Statistic]:
    """Next-state error and history gains of inputs z (a latent, the oracle's s_t or nothing)."""
    now, hist = fit.history_pair(z, fit.data.next_state_target()[rows], rows, hs)
    out: dict[str, Statistic] = {"next_state_error": now.mse}
    for h in hs:
        out[f"history_gain_h{h}"] = lambda w, n=now, p=hist[h]: n.mse(w) - p.mse(w)
    return out


def _ratio(hist, now):
    """1 - hist / now, 0 where now is 0 (works on floats and arrays)."""
    out = np.where(np.asarray(now) < 1e-9, 0.0, 1.0 - np.asarray(hist) / np.maximum(now, 1e-9))
    return float(out) if np.ndim(out) == 0 else out


def _self_statistics(fit: _Fitter, z: np.ndarray, rows: np.ndarray, hs: tuple[int, ...]) -> dict[str, Statistic]:
    """Own-latent prediction error, error ratio and conditional mutual information (the last
    two for the longest history only: what the tables show).

    The CMI is 1/2 log det(Sigma_now) - 1/2 log det(Sigma_hist) of the held-out residuals'
    second moments (units of each dimension's training variance, eigenvalues floored at
    ``VARIANCE_FLOOR``): invariant to invertible linear maps of the latent, so a dimension
    copied twice counts once, and 0 for dimensions where the past does not help (the nested
    history regressor keeps the present-only prediction there).
    """
    keep = _varying(z[np.isin(fit.data.episodes, fit.train_eps)])
    now, hist = fit.history_pair(z, z[rows + 1][:, keep], rows, hs[-1:], moments=True)
    out: dict[str, Statistic] = {"self_error": now.normalised}
    for h in hs[-1:]:
        out[f"self_cmi_h{h}"] = lambda w, n=now, p=hist[h]: 0.5 * (n.logdet(w) - p.logdet(w))
        out[f"self_ratio_h{h}"] = lambda w, n=now, p=hist[h]: _ratio(p.normalised(w), n.normalised(w))
    return out


def _probe_statistics(fit: _Fitter, z: np.ndarray) -> dict[str, Statistic]:
    """Held-out R^2 of a ridge probe z_t -> s_t: positions, velocities and both."""
    rows = np.arange(len(z))
    probe = _Fitter(fit.data, fit.train_eps, fit.test_eps, "ridge", fit.seed)
    res = probe.residuals(fit.data.state, probe.fit(z, fit.data.state, rows).yhat, rows)
    p = fit.data.position_dims
    return {"r2_qpos": lambda w: 1.0 - res.normalised(w, slice(0, p)),
            "r2_qvel": lambda w: 1.0 - res.normalised(w, slice(p, None)),
            "r2_both": lambda w: 1.0 - res.normalised(w)}


def _own_statistics(fit: _Fitter, z: np.ndarray, zhat_next: np.ndarray, rows: np.ndarray) -> dict[str, Statistic]:
    """Normalised error of a checkpoint's own transition model g(z_t, psi(a_t)) on held-out rows."""
    test = ~fit._train(rows)
    res = fit.residuals(z[rows + 1], np.asarray(zhat_next, dtype=np.float64)[rows][test], rows)
    return {"own_model_error": res.normalised}


@dataclass
class Reduction:
    """A latent measured as its leading principal components.

    Args:
        dims: the latent's own width.
        components: how many leading principal components every regressor and probe saw.
        explained: per fold, the share of the training rows' variance those components keep.
    """

    dims: int
    components: int
    explained: list[float] = field(default_factory=list)

    def describe(self) -> str:
        """'1024 -> PCA 256 (92% of the variance)', the lowest share over folds."""
        return f"{self.dims} -> PCA {self.components} ({100 * min(self.explained):.0f}% of the variance)"


def principal_components(z: np.ndarray, fit_rows: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """Every row of ``z`` projected on the ``k`` leading principal components of ``z[fit_rows]``
    (centred on their mean; no other row is looked at), and the share of the ``fit_rows``'
    variance those components keep."""
    fit = z[fit_rows]
    mean = fit.mean(axis=0)
    _, s, vt = np.linalg.svd(fit - mean, full_matrices=False)
    var = s ** 2
    return (z - mean) @ vt[:k].T, float(var[:k].sum() / max(var.sum(), _EPS))


def check_max_dims(max_dims: int | None) -> None:
    """Refuse a latent limit below 1 (None: no limit)."""
    if max_dims is not None and max_dims < 1:
        raise UsageError(f"max_dims {max_dims}: give at least 1 principal component, or None for no limit")


@dataclass
class Measures:
    """Every figure of every encoder, and each one's paired difference to the first encoder.

    ``rows[name][figure]`` is an Interval; ``paired[(a, b)][figure]`` is the Interval of a - b on
    the same held-out episodes (a: the first encoder, or every earlier one with ``all_pairs``). References (the
    oracle and actions only) have the state-anchored figures only; ``explained`` (an encoder's
    next-state error below that of actions only) is 0 for a latent that holds nothing.
    ``reduced[name]`` says how a latent wider than the limit was reduced (absent: measured whole).
    """

    rows: dict[str, dict[str, Interval]] = field(default_factory=dict)
    paired: dict[tuple[str, str], dict[str, Interval]] = field(default_factory=dict)
    heldout_episodes: int = 0
    histories: tuple[int, ...] = HISTORIES
    splits: int = 1
    reduced: dict[str, Reduction] = field(default_factory=dict)


def measure(latents: dict[str, np.ndarray], data: MarkovData, *, own: dict[str, np.ndarray] | None = None,
            histories: tuple[int, ...] | list[int] = HISTORIES, model: str = "ridge", seed: int = 0,
            splits: int = 1, references: bool = True, all_pairs: bool = False,
            max_dims: int | None = MAX_LATENT_DIMS, trim: float = TRIM,
            progress: Callable[[int, int], None] | None = None) -> Measures:
    """Measure every latent on the same rows, folds and episodes.

    Args:
        latents: name -> (N, d) latent of every row, in the order the tables list them; the
            first is what the paired differences are taken against.
        data: actions, episodes, state and reward of the rows (see MarkovData).
        own: name -> (N, d) a checkpoint's own prediction g(z_t, psi(a_t)) of z_{t+1}.
        histories: past steps of the history regressors (each gives a gain and a CMI).
        model: ``ridge`` or ``mlp`` (the state probes are always ridge).
        seed: seed of the first partition and of the MLP; partition i uses seed + i.
        splits: how many partitions into ``FOLDS`` folds to repeat the measurement on (each
            holds every episode out once; the figures are their mean).
        references: add the oracle (s_t as input) and actions-only rows when ``data.state`` is set.
        all_pairs: paired differences for every pair of latents, not only first - each other.
        max_dims: a latent wider than this is replaced, for every regressor and probe, by its
            ``max_dims`` leading principal components fitted on each fold's training episodes
            (the own-model error stays on the whole latent); None measures every latent whole.
        trim: the share of episodes the figures that are means over episodes (next-state error,
            explained, history gains) drop at each end: their trimmed mean and its interval
            (resample.trimmed_t); 0 gives the plain mean and its t interval.
        progress: called as ``progress(done, total)`` after each latent's fits on each fold
            (``total`` = splits x folds x latents, the references included).

    Raises:
        UsageError: a bad model, history, split count, max_dims or trim, or fewer than 3 episodes.
    """
    check_model(model)
    if not 0 <= trim <= MAX_TRIM:
        raise UsageError(f"--trim {trim}: give a share of episodes from 0 to {MAX_TRIM}")
    check_max_dims(max_dims)
    if splits < 1:
        raise UsageError(f"--splits {splits}: need at least 1 episode partition")
    ep = np.asarray(data.episodes)
    split_episodes(ep)   # refuses fewer than FOLDS episodes
    hs = check_histories(histories, ep)
    zs = {name: _aligned(z, data) for name, z in latents.items()}
    anchored = data.state is not None
    if anchored and references:
        zs = {**zs, ORACLE: np.asarray(data.state, dtype=np.float64), ACTIONS_ONLY: np.zeros((len(ep), 0))}
    encoders = [n for n in zs if n not in (ORACLE, ACTIONS_ONLY)]
    rows = transition_rows(ep, hs[-1])
    # per_fold[name][p][k]: the figures of partition p's fold k
    per_fold: dict[str, list[list[dict[str, Statistic]]]] = {n: [] for n in zs}
    partitions: list[list[np.ndarray]] = []
    reduced: dict[str, Reduction] = {}
    done = 0
    for i in range(splits):
        folds = partition_episodes(ep, seed + i)
        partitions.append(folds)
        for name in zs:
            per_fold[name].append([])
        for test_eps in folds:
            fit = _Fitter(data, np.setdiff1d(np.unique(ep), test_eps), test_eps, model, seed + i)
            for name, whole in zs.items():
                per_fold[name][i].append(_fold_statistics(fit, name, whole, rows, hs, encoders, own, max_dims,
                                                          reduced))
                done += 1
                if progress is not None:
                    progress(done, splits * len(folds) * len(zs))
    if anchored and references:  # what the latent explains of the next state beyond the actions alone
        for name in encoders:
            for base_p, stats_p in zip(per_fold[ACTIONS_ONLY], per_fold[name]):
                for base, stats in zip(base_p, stats_p):
                    stats["explained"] = difference([base["next_state_error"]], [stats["next_state_error"]])[0]
    out = Measures(heldout_episodes=len(np.unique(ep)), histories=hs, splits=splits, reduced=reduced)
    for name, stats in per_fold.items():
        out.rows[name] = {k: combined(partitions, _figure(stats, k), _trim(k, trim)) for k in stats[0][0]}
    for a, b in _pairs(encoders, all_pairs):
        shared = [k for k in per_fold[a][0][0] if k in per_fold[b][0][0]]
        out.paired[(a, b)] = {k: combined(partitions, [difference(fa, fb) for fa, fb in
                                                       zip(_figure(per_fold[a], k), _figure(per_fold[b], k))],
                                            _trim(k, trim))
                              for k in shared}
    return out


def _trim(key: str, trim: float) -> float:
    """The trim of a figure: ``trim`` for a mean over episodes, 0 for the others (ratios, log
    determinants, R^2: not means of per-episode values)."""
    return trim if is_mean_figure(key) else 0.0


def _figure(stats: list[list[dict[str, Statistic]]], key: str) -> list[list[Statistic]]:
    """One figure's statistic of every fold of every partition."""
    return [[fold[key] for fold in part] for part in stats]


def _fold_statistics(fit: _Fitter, name: str, whole: np.ndarray, rows: np.ndarray, hs: tuple[int, ...],
                     encoders: list[str], own: dict[str, np.ndarray] | None, max_dims: int | None,
                     reduced: dict[str, Reduction]) -> dict[str, Statistic]:
    """Every figure of one latent (or reference) on one fold."""
    z = whole
    if name in encoders and max_dims is not None and whole.shape[1] > max_dims:
        z, kept = principal_components(whole, np.isin(fit.data.episodes, fit.train_eps), max_dims)
        reduced.setdefault(name, Reduction(whole.shape[1], z.shape[1])).explained.append(kept)
    stats = _state_statistics(fit, z, rows, hs) if fit.data.state is not None else {}
    if name in encoders:
        stats.update(_self_statistics(fit, z, rows, hs))
        if fit.data.state is not None:
            stats.update(_probe_statistics(fit, z))
        if own and own.get(name) is not None:
            stats.update(_own_statistics(fit, whole, own[name], rows))
    return stats


def _pairs(names: list[str], all_pairs: bool) -> list[tuple[str, str]]:
    """(first, other) for every other encoder, or every (earlier, later) pair."""
    if all_pairs:
        return [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    return [(names[0], b) for b in names[1:]]


# one-figure helpers (the paper's point mass in the tests, quick looks from Python)
def _one(z: np.ndarray, a: np.ndarray, episode_ids: np.ndarray, figure: str, *, history: int = 2,
         model: str = "ridge", seed: int = 0, state: np.ndarray | None = None) -> Interval:
    a = np.asarray(a, dtype=np.float64)
    data = MarkovData(a[:, None] if a.ndim == 1 else a, np.asarray(episode_ids), state)
    m = measure({"z": z}, data, histories=(history,), model=model, seed=seed, references=False)
    return m.rows["z"][figure]


def prediction_error(z, a, episode_ids, *, model: str = "ridge", seed: int = 0) -> float:
    """Held-out error of f(z_t, a_t) -> z_{t+1}, MSE / Var(z_{t+1}) averaged over dimensions.

    0 is perfect; about 1 is no better than predicting the mean.
    """
    return _one(z, a, episode_ids, "self_error", history=1, model=model, seed=seed).value


def markov_gap(z, a, episode_ids, *, history: int = 2, model: str = "ridge", seed: int = 0) -> float:
    """The self-prediction error ratio 1 - E_hist / E_now (diluted by unpredictable dimensions)."""
    return markov_gap_interval(z, a, episode_ids, history=history, model=model, seed=seed).value


def markov_gap_interval(z, a, episode_ids, *, history: int = 2, model: str = "ridge", seed: int = 0) -> Interval:
    """``markov_gap`` with its 95% interval over episodes."""
    return _one(z, a, episode_ids, f"self_ratio_h{history}", history=history, model=model, seed=seed)


def self_cmi(z, a, episode_ids, *, history: int = 2, model: str = "ridge", seed: int = 0) -> float:
    """I(z_{t+1}; z_{t-1..t-h}, a_{t-1..t-h} | z_t, a_t) in nats, Gaussian, on held-out residuals."""
    return _one(z, a, episode_ids, f"self_cmi_h{history}", history=history, model=model, seed=seed).value


def state_probe(z: np.ndarray, states: dict[str, np.ndarray], episode_ids: np.ndarray,
                seed: int = 0) -> dict[str, float]:
    """Held-out R^2 of a ridge regression from z to the physics state.

    Args:
        z: latents (N, d).
        states: {"qpos": (N, nq)} and optionally {"qvel": (N, nv)}.
        episode_ids: (N,) episode of each row.

    Returns:
        {"qpos": R^2, "qvel": R^2, "both": R^2} (R^2 averaged over state dimensions; "qvel" and
        "both" only when qvel is given).
    """
    qpos = np.asarray(states["qpos"], dtype=np.float64).reshape(len(z), -1)
    parts = [qpos] + ([np.asarray(states["qvel"], dtype=np.float64).reshape(len(z), -1)] if "qvel" in states else [])
    data = MarkovData(np.zeros((len(z), 1)), np.asarray(episode_ids), np.concatenate(parts, axis=1),
                      position_dims=qpos.shape[1])
    rows = measure({"z": z}, data, histories=(1,), seed=seed, references=False).rows["z"]
    out = {"qpos": rows["r2_qpos"].value}
    if "qvel" in states:
        out.update(qvel=rows["r2_qvel"].value, both=rows["r2_both"].value)
    return out


__all__ = ["FOLDS", "HISTORIES", "MAX_LATENT_DIMS", "MIN_INTERVAL_EPISODES", "MODELS", "Interval", "MarkovData",
           "Measures", "Reduction", "markov_gap", "markov_gap_interval", "measure", "prediction_error",
           "principal_components", "self_cmi", "split_episodes", "state_probe", "transition_rows"]
