"""The Markov metrics on a system with a known answer, against plain re-computations, and `cody markov`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.analysis.markov import (ACTIONS_ONLY, ORACLE, MarkovData, markov_gap,
                                        markov_gap_interval, measure, prediction_error, self_cmi, split_episodes,
                                        state_probe, transition_rows)
from cody_tools.analysis.markov_run import error_bar, format_paired, markov_png
from cody_tools.analysis.regress import RIDGE_ALPHAS, mlp_grouped, ridge_grouped, ridge_path
from cody_tools.analysis.resample import (MIN_INTERVAL_EPISODES, VARIANCE_FLOOR, Residuals, combined,
                                          partition_episodes, t_quantile)
from cody_tools.errors import UsageError
from cody_tools.fileio import file_digest


def point_mass(episodes: int = 10, steps: int = 200, dt: float = 0.1, noise: float = 0.05, seed: int = 0):
    """The paper's example: state (position, velocity), actions a bounded acceleration."""
    rng = np.random.default_rng(seed)
    states, actions, eps = [], [], []
    for e in range(episodes):
        x, v = rng.normal(), 0.5 * rng.normal()
        for _ in range(steps):
            a = rng.uniform(-1, 1)
            states.append((x, v))
            actions.append(a)
            eps.append(e)
            x, v = x + v * dt, v + a * dt + noise * rng.normal()  # process noise: still Markov
    return np.array(states), np.array(actions)[:, None], np.array(eps)


STATES, ACTIONS, EPISODES = point_mass()


def test_full_state_is_markov():
    assert abs(markov_gap(STATES, ACTIONS, EPISODES)) < 0.05


def test_position_alone_is_far_from_markov():
    # velocity is missing from the present but can be read off the past positions
    assert markov_gap(STATES[:, :1], ACTIONS, EPISODES) > 0.5


def test_noise_is_unpredictable():
    noise = np.random.default_rng(1).normal(size=(len(EPISODES), 5))
    assert prediction_error(noise, ACTIONS, EPISODES) == pytest.approx(1.0, abs=0.05)


def test_full_state_is_predictable():
    assert prediction_error(STATES, ACTIONS, EPISODES) < 0.05


def test_state_probe_reads_the_state():
    z = np.concatenate([STATES @ np.array([[1.0, 0.5], [-0.3, 2.0]]),
                        np.random.default_rng(2).normal(size=(len(STATES), 3))], axis=1)
    r2 = state_probe(z, {"qpos": STATES[:, :1], "qvel": STATES[:, 1:]}, EPISODES)
    assert set(r2) == {"qpos", "qvel", "both"}
    assert r2["qpos"] > 0.99 and r2["qvel"] > 0.99 and r2["both"] > 0.99
    noise = np.random.default_rng(3).normal(size=(len(STATES), 4))
    assert state_probe(noise, {"qpos": STATES[:, :1]}, EPISODES)["qpos"] < 0.05


def test_mlp_regressor_is_available():
    noise = np.random.default_rng(4).normal(size=(len(EPISODES), 3))
    assert prediction_error(noise, ACTIONS, EPISODES, model="mlp") == pytest.approx(1.0, abs=0.15)


def test_a_constant_latent_is_measured_by_the_mlp_too():
    # its next latent has no varying dimension: nothing to fit, where the MLP used to crash
    states, actions, episodes = point_mass(episodes=6, steps=40)
    data = MarkovData(actions, episodes, states, position_dims=1)
    m = measure({"constant": np.ones((len(states), 3))}, data, histories=(1,), model="mlp", references=False)
    r = m.rows["constant"]
    assert r["self_error"].value == 0 and r["self_cmi_h1"].value == 0
    assert r["next_state_error"].value > 0.5   # it still leaves the next state unexplained


def test_folds_are_by_episode_hold_each_out_once_and_rows_stay_inside_episodes():
    folds = partition_episodes(EPISODES, seed=0)
    assert sorted(len(f) for f in folds) == [3, 3, 4]
    assert np.array_equal(np.sort(np.concatenate(folds)), np.arange(10))      # every episode once
    for k in range(3):
        train, test = split_episodes(EPISODES, seed=0, fold=k)
        assert np.array_equal(test, folds[k]) and not set(train) & set(test) and len(train) + len(test) == 10
    assert not all(np.array_equal(a, b) for a, b in zip(folds, partition_episodes(EPISODES, seed=1)))
    rows = transition_rows(EPISODES, history=2)
    # row t is used with t-2 .. t+1: all four in the same episode
    for k in (-2, -1, 1):
        assert np.all(EPISODES[rows + k] == EPISODES[rows])
    assert len(rows) == 10 * (200 - 3)


def _residuals(y, yhat, eps):
    return Residuals.of(y, yhat, eps, np.unique(eps), np.zeros(y.shape[1]), np.ones(y.shape[1]))


def normalised_error(y, yhat):
    return _residuals(y, yhat, np.repeat(np.arange(5), len(y) // 5)).normalised(np.ones(5))


def test_normalised_error_matches_plain_loops():
    rng = np.random.default_rng(5)
    y, yhat = rng.normal(size=(50, 3)) * [1, 2, 3], rng.normal(size=(50, 3))
    expected = 0.0
    for d in range(3):
        mse = sum((y[i, d] - yhat[i, d]) ** 2 for i in range(50)) / 50
        mean = sum(y[:, d]) / 50
        var = sum((y[i, d] - mean) ** 2 for i in range(50)) / 50
        expected += mse / var / 3
    assert normalised_error(y, yhat) == pytest.approx(expected)
    # a constant latent is perfectly predictable: the metric says so (and cannot say more)
    assert normalised_error(np.ones((10, 2)), np.ones((10, 2))) == 0.0


def test_episode_weights_equal_resampling_the_rows():
    # episodes weighted by how often a resample drew them give what the resampled rows give, computed plainly
    rng = np.random.default_rng(11)
    eps = np.repeat(np.arange(6), 20)
    y, yhat = rng.normal(size=(120, 3)), rng.normal(size=(120, 3))
    res = _residuals(y, yhat, eps)
    w = np.stack([np.bincount(rng.integers(0, 6, 6), minlength=6) for _ in range(4)]).astype(float)
    for weights in w:
        idx = np.concatenate([np.flatnonzero(eps == e) for e in range(6) for _ in range(int(weights[e]))])
        r = y[idx] - yhat[idx]
        assert res.mse(weights) == pytest.approx(float((r ** 2).mean()))
        assert res.normalised(weights) == pytest.approx(float(((r ** 2).mean(axis=0) / y[idx].var(axis=0)).mean()))
        cov = r.T @ r / len(r)
        assert res.logdet(weights) == pytest.approx(np.linalg.slogdet(cov)[1])
    assert np.allclose(res.mse(w), [res.mse(x) for x in w])  # a stack of resamples at once


def _fold_means(x: np.ndarray, folds: list[np.ndarray]):
    """Per fold, the weighted mean of its episodes' values (what a figure over equal episodes is)."""
    return [lambda w, v=x[f]: np.atleast_2d(w) @ v / np.atleast_2d(w).sum(axis=1) if np.ndim(w) > 1
            else float(w @ v / w.sum()) for f in folds]


def test_the_interval_of_a_mean_is_the_t_interval_of_the_episode_values():
    x = np.random.default_rng(8).lognormal(size=30)
    parts = [partition_episodes(np.arange(30), seed) for seed in (0, 1)]
    iv = combined(parts[:1], [_fold_means(x, parts[0])])
    half = t_quantile(29) * x.std(ddof=1) / np.sqrt(30)           # plainly: mean +- t s / sqrt(n)
    assert iv.value == pytest.approx(x.mean()) and iv.episodes == 30
    assert (iv.low, iv.high) == (pytest.approx(x.mean() - half), pytest.approx(x.mean() + half))
    assert t_quantile(29) == pytest.approx(2.045, abs=1e-3)
    np.testing.assert_allclose(iv.episode_values, x, atol=1e-6)   # a mean's pseudo-values: the values themselves
    # another partition of the same values: the same figure, and no spread between partitions
    two = combined(parts, [_fold_means(x, p) for p in parts])
    assert two.value == pytest.approx(iv.value) and two.split_sd == pytest.approx(0, abs=1e-12)
    assert two.low == pytest.approx(iv.low)
    # below MIN_INTERVAL_EPISODES: the estimate alone
    few = partition_episodes(np.arange(MIN_INTERVAL_EPISODES - 1), 0)
    small = combined([few], [_fold_means(x, few)])
    assert small.low is None and small.high is None and small.value == pytest.approx(x[:MIN_INTERVAL_EPISODES - 1].mean())


def test_the_trimmed_interval_of_a_mean_is_the_tukey_mclaughlin_interval_of_the_episode_values():
    from scipy.stats import trim_mean
    from scipy.stats.mstats import winsorize

    x = np.random.default_rng(8).lognormal(size=40)
    x[3] = 40.0                                                   # one episode far off
    parts = [partition_episodes(np.arange(40), seed) for seed in (0, 1)]
    iv = combined(parts[:1], [_fold_means(x, parts[0])], trim=0.1)
    # plainly: k = 4 of 40 dropped at each end, the sd of the values winsorized there over 0.8 sqrt(n)
    se = np.asarray(winsorize(x, limits=(0.1, 0.1))).std(ddof=1) / (0.8 * np.sqrt(40))
    half = t_quantile(40 - 8 - 1) * se
    assert iv.value == pytest.approx(trim_mean(x, 0.1)) and iv.mean == pytest.approx(x.mean())
    assert (iv.low, iv.high) == (pytest.approx(iv.value - half), pytest.approx(iv.value + half))
    assert iv.trim == 0.1 and iv.as_dict()["trim"] == 0.1
    np.testing.assert_allclose(iv.episode_values, x, atol=1e-6)
    two = combined(parts, [_fold_means(x, p) for p in parts], trim=0.1)   # same values, another partition
    assert two.value == pytest.approx(iv.value) and two.low == pytest.approx(iv.low)
    plain = combined(parts[:1], [_fold_means(x, parts[0])])
    assert plain.trim == 0.0 and plain.mean is None and plain.value == pytest.approx(x.mean())
    # a stack of samples (what the coverage simulation forms) gives each sample's own interval
    from cody_tools.analysis.resample import trimmed_t

    stack = np.stack([x, x[::-1] * 2, np.sort(x)])
    est, se, df = trimmed_t(stack, 0.1)
    for row, e, s in zip(stack, est, se):
        assert (e, s, df) == (pytest.approx(trimmed_t(row, 0.1)[0]), pytest.approx(trimmed_t(row, 0.1)[1]), 31)


def test_the_population_trimmed_mean_counts_a_straddling_value_in_part():
    from cody_tools.analysis.resample import population_trimmed_mean

    x = np.arange(1.0, 11.0)[::-1]                    # 10 values: 10% is one value at each end
    assert population_trimmed_mean(x, 0.1) == pytest.approx(np.arange(2.0, 10.0).mean())
    # 5% is half of the lowest and half of the highest value
    w = np.r_[0.5, np.ones(8), 0.5]
    assert population_trimmed_mean(x, 0.05) == pytest.approx(float(w @ np.arange(1.0, 11.0) / w.sum()))
    assert population_trimmed_mean(x, 0.0) == pytest.approx(x.mean())


def test_measure_trims_the_means_over_episodes_only():
    rng = np.random.default_rng(3)
    eps = np.repeat(np.arange(24), 30)
    data = MarkovData(actions=rng.normal(size=(len(eps), 1)), episodes=eps, state=rng.normal(size=(len(eps), 2)),
                      position_dims=1)
    z = {"a": rng.normal(size=(len(eps), 3)), "b": rng.normal(size=(len(eps), 3))}
    trimmed = measure(z, data, histories=(1,), trim=0.1)
    plain = measure(z, data, histories=(1,), trim=0.0)
    for key, iv in trimmed.rows["a"].items():
        assert iv.trim == (0.1 if key in ("next_state_error", "explained", "history_gain_h1") else 0.0), key
        if iv.trim:   # the trimmed mean of the very values the plain mean averages
            from scipy.stats import trim_mean

            vals = np.asarray(plain.rows["a"][key].episode_values)
            assert iv.value == pytest.approx(trim_mean(vals, 0.1), abs=1e-6)
            assert iv.mean == pytest.approx(plain.rows["a"][key].value)
        else:
            assert iv.value == pytest.approx(plain.rows["a"][key].value)
    with pytest.raises(UsageError, match="--trim 0.3"):
        measure(z, data, histories=(1,), trim=0.3)


def test_the_interval_of_a_ratio_is_the_plain_jackknife():
    # a non-linear figure (a ratio of sums): leave-one-episode-out values by a plain loop
    rng = np.random.default_rng(9)
    a, b = rng.gamma(2.0, size=24), rng.gamma(3.0, size=24)
    folds = partition_episodes(np.arange(24), 4)
    ratio = [lambda w, f=f: (np.atleast_2d(w) @ a[f]) / (np.atleast_2d(w) @ b[f]) if np.ndim(w) > 1
             else float(w @ a[f] / (w @ b[f])) for f in folds]
    iv = combined([folds], [ratio])

    def figure(keep):   # the folds' ratios, weighted by how many episodes each keeps
        parts = [(np.isin(f, keep).sum(), a[np.intersect1d(f, keep)].sum() / b[np.intersect1d(f, keep)].sum())
                 for f in folds]
        return sum(n * r for n, r in parts) / sum(n for n, _ in parts)

    full = figure(np.arange(24))
    loo = np.array([figure(np.delete(np.arange(24), i)) for i in range(24)])
    se = np.sqrt(23 / 24 * ((loo - loo.mean()) ** 2).sum())
    assert iv.value == pytest.approx(full) and iv.se == pytest.approx(se)
    assert iv.high - iv.low == pytest.approx(2 * t_quantile(23) * se)


def test_ridge_path_is_sklearn_ridge():
    from sklearn.linear_model import Ridge

    rng = np.random.default_rng(2)
    x, xt = rng.normal(size=(200, 6)), rng.normal(size=(30, 6))
    y = x @ rng.normal(size=(6, 2)) + rng.normal(size=(200, 2)) + 3.0
    path = ridge_path(x, y, xt, np.array([1e-6, 1.0, 100.0]))
    for i, alpha in enumerate([1e-6, 1.0, 100.0]):
        np.testing.assert_allclose(path[i], Ridge(alpha=alpha).fit(x, y).predict(xt), atol=1e-9)


def test_intervals_need_min_interval_episodes():
    states, actions, eps = point_mass(episodes=30, steps=100)
    iv = markov_gap_interval(states[:, :1], actions, eps)
    assert iv.episodes == 30 and iv.low < iv.value < iv.high and len(iv.episode_values) == 30
    # 10 episodes: too few for an interval that covers what it claims, so there is none
    few = markov_gap_interval(STATES[:, :1], ACTIONS, EPISODES)
    assert few.episodes == 10 < MIN_INTERVAL_EPISODES and few.low is None and few.high is None
    assert few.value == pytest.approx(markov_gap(STATES[:, :1], ACTIONS, EPISODES))


# the measures that compare encoders: the point mass's known answers (docs/metrics.md, Validation)
PM_STATES, PM_ACTIONS, PM_EPISODES = point_mass(episodes=30, steps=100)
PM_DATA = MarkovData(PM_ACTIONS, PM_EPISODES, PM_STATES, position_dims=1)


def _noise(k: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(len(PM_STATES), k))


@pytest.fixture(scope="module")
def point_mass_measures():
    pos = PM_STATES[:, :1]
    latents = {"full": PM_STATES, "full+10": np.c_[PM_STATES, _noise(10)], "pos": pos,
               "pos+1": np.c_[pos, _noise(1)], "pos+10": np.c_[pos, _noise(10)],
               "no velocity": np.c_[pos, pos ** 2, _noise(2, 1)],          # velocity dropped from a richer latent
               "with velocity": np.c_[PM_STATES, pos ** 2, _noise(2, 1)],
               "constant": np.ones((len(pos), 3))}
    return measure(latents, PM_DATA, histories=(2,), seed=0)


def test_full_state_is_markov_by_every_measure(point_mass_measures):
    for name in ("full", "full+10"):
        r = point_mass_measures.rows[name]
        assert abs(r["history_gain_h2"].value) < 0.01 and abs(r["self_cmi_h2"].value) < 0.05, name
        assert r["next_state_error"].value < 0.05
    oracle = point_mass_measures.rows[ORACLE]  # the true state: the floor, gain near 0 by construction
    assert abs(oracle["history_gain_h2"].value) < 0.01 and oracle["next_state_error"].value < 0.05


def test_position_alone_is_non_markov_and_noise_dimensions_do_not_dilute_it(point_mass_measures):
    rows = point_mass_measures.rows
    gains = [rows[n]["history_gain_h2"].value for n in ("pos", "pos+1", "pos+10")]
    cmis = [rows[n]["self_cmi_h2"].value for n in ("pos", "pos+1", "pos+10")]
    ratios = [rows[n]["self_ratio_h2"].value for n in ("pos", "pos+1", "pos+10")]
    assert min(gains) > 0.1 and min(cmis) > 1.0
    # appended dimensions that nothing predicts leave the new measures where they were ...
    assert max(gains) - min(gains) < 0.02 and max(cmis) - min(cmis) < 0.2
    for name in ("pos", "pos+1", "pos+10"):
        assert rows[name]["history_gain_h2"].low > 0.05 and rows[name]["self_cmi_h2"].low > 0.5, name
    # ... while the old ratio falls from near 1 to near 0 with one of them: the dilution
    assert ratios[0] > 0.9 and ratios[1] < 0.1 and ratios[2] < 0.1


def test_velocity_dropped_from_a_richer_latent_shows_as_a_gain(point_mass_measures):
    rows = point_mass_measures.rows
    assert rows["no velocity"]["history_gain_h2"].value > 0.1 > abs(rows["with velocity"]["history_gain_h2"].value)
    assert rows["no velocity"]["self_cmi_h2"].value > 0.5
    diff = point_mass_measures.paired[("full", "no velocity")]["history_gain_h2"]   # full - no velocity
    assert diff.high < 0 and diff.separated


def test_a_constant_latent_is_reported_as_holding_nothing_not_as_markov(point_mass_measures):
    from cody_tools.analysis.markov_run import _holds_nothing

    r = point_mass_measures.rows["constant"]
    assert r["self_cmi_h2"].value == 0 and r["self_error"].value == 0      # trivially "Markov" on itself
    assert r["next_state_error"].value > 0.8                                # but it leaves the next state unexplained
    assert abs(r["explained"].value) < 0.01 and r["explained"].low <= 0 <= r["explained"].high
    # the same next-state error as no latent at all, and a gain that is the actions' own
    assert r["next_state_error"].value == pytest.approx(point_mass_measures.rows[ACTIONS_ONLY]["next_state_error"].value)
    full = point_mass_measures.rows["full"]["explained"]   # wide: episodes wander to very different distances
    assert full.value > 0.5 and full.low > 0.25
    assert full.mean > full.value   # the few episodes that wander furthest pull the plain mean up (1.14 vs 0.93)
    lines = _holds_nothing(point_mass_measures, ["full", "constant"])
    assert len(lines) == 1 and lines[0].startswith("constant: ") and "holds (almost) nothing" in lines[0]


def test_self_cmi_matches_a_plain_recomputation(monkeypatch):
    # ridge at one small penalty, fitted plainly with scikit-learn on the same split; per latent
    # dimension the history prediction is kept where it beat the present-only one in 5-fold
    # cross-validation over training episodes; residuals in units of the training standard
    # deviation; then 1/2 log det ratio of their second moments
    from sklearn.linear_model import Ridge

    import cody_tools.analysis.regress as regress

    z = np.c_[PM_STATES[:, :1], _noise(2, 4)]
    rows = transition_rows(PM_EPISODES, 2)
    ep = PM_EPISODES[rows]
    y = z[rows + 1]

    def fold_cmi(train):
        tr = np.isin(ep, train)
        fold = np.searchsorted(np.unique(ep[tr]), ep[tr]) % 5
        ys = (y - y[tr].mean(0)) / y[tr].std(0)

        def fit(h):
            x = np.concatenate([np.c_[z[rows - k], PM_ACTIONS[rows - k]] for k in range(h + 1)], axis=1)
            cv = np.zeros(y.shape[1])
            for k in range(5):
                f, v = np.flatnonzero(tr)[fold != k], np.flatnonzero(tr)[fold == k]
                m, sd = x[f].mean(0), x[f].std(0)
                cv += ((Ridge(alpha=1e-3).fit((x[f] - m) / sd, ys[f]).predict((x[v] - m) / sd) - ys[v]) ** 2).sum(0)
            m, sd = x[tr].mean(0), x[tr].std(0)
            return ys[~tr] - Ridge(alpha=1e-3).fit((x[tr] - m) / sd, ys[tr]).predict((x[~tr] - m) / sd), cv

        (now, cv_now), (hist, cv_hist) = fit(0), fit(2)
        hist = np.where(cv_hist < cv_now, hist, now)
        return 0.5 * (logdet(now) - logdet(hist))

    def logdet(r):
        return np.log(np.maximum(np.linalg.eigvalsh(r.T @ r / len(r)), VARIANCE_FLOOR)).sum()

    # each fold held out once, its CMI weighted by its episode count
    parts = [split_episodes(PM_EPISODES, 0, k) for k in range(3)]
    expected = sum(len(test) * fold_cmi(train) for train, test in parts) / 30
    monkeypatch.setattr(regress, "RIDGE_ALPHAS", (1e-3,))
    got = self_cmi(z, PM_ACTIONS, PM_EPISODES, history=2)
    assert got == pytest.approx(expected, rel=1e-6)
    assert got > 1.0


def test_paired_differences_use_the_same_resamples():
    # the same latent twice: every paired difference is exactly 0 with a zero-width interval,
    # while each one's own interval is wide; a worse latent is "separate"
    z = np.c_[PM_STATES[:, :1], _noise(1, 2)]
    m = measure({"a": z, "b": z.copy(), "c": np.c_[PM_STATES, _noise(1, 2)]}, PM_DATA, histories=(2,), seed=0)
    same = m.paired[("a", "b")]["history_gain_h2"]
    assert same.value == 0 and same.low == 0 and same.high == 0 and not same.separated
    assert m.rows["a"]["history_gain_h2"].high - m.rows["a"]["history_gain_h2"].low > 0.01
    assert m.paired[("a", "c")]["history_gain_h2"].separated and m.paired[("a", "c")]["history_gain_h2"].low > 0
    text = format_paired([{"a": "a", "b": n, "heldout_episodes": 30,
                           "metrics": {k: v.as_dict() for k, v in m.paired[("a", n)].items()}} for n in ("b", "c")],
                         [{"histories": [2]}])
    assert "not separated" in text.splitlines()[2] and " separate" in text.splitlines()[3]


def test_splits_average_over_seeded_partitions():
    z = np.c_[PM_STATES[:, :1], _noise(1, 3)]
    one = [measure({"z": z}, PM_DATA, histories=(2,), seed=s, references=False, trim=0).rows["z"]["history_gain_h2"]
           for s in (5, 6, 7)]
    three = measure({"z": z}, PM_DATA, histories=(2,), seed=5, splits=3, references=False,
                    trim=0).rows["z"]["history_gain_h2"]
    assert three.splits == 3 and three.value == pytest.approx(np.mean([i.value for i in one]))
    assert three.split_sd == pytest.approx(np.std([i.value for i in one], ddof=1))
    # the jackknife of the mean over partitions: its standard error is at most the mean of theirs
    # (the norm of a mean of leave-one-out deviations is at most the mean of their norms)
    assert 0 < three.se <= np.mean([i.se for i in one]) + 1e-12 and three.episodes == 30
    np.testing.assert_allclose(three.episode_values, np.mean([i.episode_values for i in one], axis=0), atol=1e-5)
    # trimmed: the trimmed mean of those averaged episode values; the sd: of each partition's trimmed mean
    from scipy.stats import trim_mean

    cut = measure({"z": z}, PM_DATA, histories=(2,), seed=5, splits=3, references=False,
                  trim=0.1).rows["z"]["history_gain_h2"]
    assert cut.value == pytest.approx(trim_mean(np.mean([i.episode_values for i in one], axis=0), 0.1), abs=1e-5)
    assert cut.split_sd == pytest.approx(np.std([trim_mean(i.episode_values, 0.1) for i in one], ddof=1), abs=1e-5)


def test_bad_histories_and_splits_are_refused():
    with pytest.raises(UsageError, match=r"--history 200: longer than the shortest episode allows \(100 steps\)"):
        measure({"z": PM_STATES}, PM_DATA, histories=(1, 200))
    with pytest.raises(UsageError, match="--splits 0"):
        measure({"z": PM_STATES}, PM_DATA, splits=0)
    with pytest.raises(UsageError, match="at least 1"):
        measure({"z": PM_STATES}, PM_DATA, histories=(0,))


def test_ridge_penalty_is_chosen_by_episode_so_duplicate_frames_do_not_leak():
    # pure-noise targets: the best penalty is the largest. Each frame appears twice in a row (as
    # neighbouring frames nearly do): leave-one-frame-out then sees every left-out frame's twin
    # and picks a weaker penalty; choosing by episode is not fooled
    rng = np.random.default_rng(0)
    x, y, groups = rng.normal(size=(120, 60)), rng.normal(size=(120, 3)), np.repeat(np.arange(10), 12)
    x2, y2, g2 = np.repeat(x, 2, axis=0), np.repeat(y, 2, axis=0), np.repeat(groups, 2)
    from sklearn.linear_model import RidgeCV
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    def by_frame(xx, yy):
        return make_pipeline(StandardScaler(), RidgeCV(alphas=RIDGE_ALPHAS)).fit(xx, yy)[-1].alpha_

    assert by_frame(x, y) == max(RIDGE_ALPHAS) > by_frame(x2, y2)  # the leak, as 0.2's ridge had it
    assert np.all(ridge_grouped(x, y, groups).alpha == max(RIDGE_ALPHAS))
    assert np.all(ridge_grouped(x2, y2, g2).alpha == max(RIDGE_ALPHAS))
    # and the grouped choice predicts new episodes no worse than the mean, the leaky one worse
    xt, yt = rng.normal(size=(600, 60)), rng.normal(size=(600, 3))
    leaky = make_pipeline(StandardScaler(), RidgeCV(alphas=RIDGE_ALPHAS)).fit(x2, y2)
    assert normalised_error(yt, ridge_grouped(x2, y2, g2)(xt)) < 1.05 < normalised_error(yt, leaky.predict(xt))


def test_mlp_early_stops_on_whole_training_episodes(monkeypatch):
    from sklearn.neural_network import MLPRegressor

    seen = []
    original = MLPRegressor.partial_fit
    monkeypatch.setattr(MLPRegressor, "partial_fit", lambda self, x, y: seen.append(len(x)) or original(self, x, y))
    lengths = np.arange(10, 20)  # distinct episode lengths: the fitted row count tells which were held out
    groups = np.repeat(np.arange(10), lengths)
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(len(groups), 4)), rng.normal(size=(len(groups), 2))
    mlp_grouped(x, y, groups, seed=0)
    held = len(groups) - seen[0]
    assert len(set(seen)) == 1 and 1 <= len(seen) <= 200
    # two whole episodes (20% of 10) are held out: their lengths sum to what the fit never saw
    assert any(a + b == held for i, a in enumerate(lengths) for b in lengths[i + 1:])


def test_mlp_sees_a_new_minibatch_order_each_epoch_and_one_seed_one_fit(monkeypatch):
    from sklearn.neural_network import MLPRegressor

    import cody_tools.analysis.regress as regress

    epochs: list[list[np.ndarray]] = []
    fit, backprop = MLPRegressor.partial_fit, MLPRegressor._backprop

    def one_epoch(self, x, y):
        epochs.append([])
        return fit(self, x, y)

    def one_batch(self, x, *rest):
        epochs[-1].append(np.array(x[:, 0]))   # each row's first input: the order the rows come in
        return backprop(self, x, *rest)

    monkeypatch.setattr(MLPRegressor, "partial_fit", one_epoch)
    monkeypatch.setattr(MLPRegressor, "_backprop", one_batch)
    monkeypatch.setattr(regress, "MLP_EPOCHS", 3)
    groups = np.repeat(np.arange(10), 50)
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(len(groups), 4)), rng.normal(size=(len(groups), 2))
    first = mlp_grouped(x, y, groups, seed=5)
    orders = [np.concatenate(batches) for batches in epochs]
    assert len(orders) == 3 and all(len(e) > 1 for e in epochs)      # several minibatches per epoch
    assert all(np.array_equal(np.sort(o), np.sort(orders[0])) for o in orders)   # the same rows
    assert not np.array_equal(orders[0], orders[1]) and not np.array_equal(orders[1], orders[2])
    epochs.clear()
    again = mlp_grouped(x, y, groups, seed=5)
    assert all(np.array_equal(a, b) for a, b in zip(orders, [np.concatenate(e) for e in epochs]))
    assert np.array_equal(first(x), again(x))
    assert not np.array_equal(first(x), mlp_grouped(x, y, groups, seed=6)(x))


def test_error_bars_are_clipped_where_the_estimate_lies_outside_its_interval(tmp_path):
    skewed = {"value": 1.0, "low": 1.2, "high": 1.5, "median": 1.3, "episodes": 10, "splits": 1, "split_sd": None}
    assert error_bar(skewed) == (0.0, pytest.approx(0.5))
    assert error_bar({"value": 0.2, "low": None, "high": None, "median": None, "episodes": 3}) == (0.0, 0.0)
    keys = ["next_state_error", "explained", "history_gain_h2", "self_cmi_h2", "self_ratio_h2", "r2_qpos",
            "r2_qvel", "own_model_error"]
    row = {"name": "a", "checkpoint": "a/encoder.pt", "method": "cody", "metrics": {k: dict(skewed) for k in keys},
           "model": "ridge", "heldout_episodes": 10, "histories": [2], "splits": 1}
    ref = {**row, "name": ORACLE, "method": "reference", "metrics": {"next_state_error": dict(skewed)}}
    assert markov_png([row, ref], tmp_path / "m.png").is_file()  # negative lengths would raise in matplotlib


def test_bad_inputs():
    with pytest.raises(UsageError, match="model"):
        prediction_error(STATES, ACTIONS, EPISODES, model="svm")
    with pytest.raises(UsageError, match="3 episodes"):
        prediction_error(STATES[:200], ACTIONS[:200], EPISODES[:200])
    with pytest.raises(ValueError, match="align"):
        prediction_error(STATES, ACTIONS[:10], EPISODES)


runner = CliRunner()


def test_cli_markov_compares_checkpoints_on_shared_observations(smoke_run, tmp_path):
    import shutil

    other = tmp_path / "copy-run"
    shutil.copytree(smoke_run, other, ignore=shutil.ignore_patterns("analysis", "snapshot.pt", "tb"))
    out = tmp_path / "out"
    result = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), str(other / "encoder.pt"),
                                 "--episodes", "20", "--model", "ridge", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "prediction error" in result.output and "regressor: ridge" in result.output
    # two checkpoints compared: random actions, so that neither encoder drives the rollouts
    assert "rollouts: 20 episodes of random actions" in result.output and "acts on the latents" not in result.output  # no policy warning
    doc = json.loads((out / "markov.json").read_text())
    rows = [r for r in doc["rows"] if r["method"] != "reference"]
    assert len(rows) == 2 and (out / "markov.png").is_file()
    assert [r["name"] for r in doc["rows"][2:]] == [ORACLE, ACTIONS_ONLY]  # the references, on the same rows
    # each encoder's digest, by which cody report joins it to its transfer arms (a copy: the same)
    assert [r["digest"] for r in doc["rows"]] == [file_digest(smoke_run / "encoder.pt")] * 2 + [None, None]
    assert rows[0]["policy"] == "random actions" and rows[0]["heldout_episodes"] == 20
    # the same encoder on the same observations: the same figures (its latents come once from the
    # rollout, once re-encoded in other batches, so they agree to float rounding, not bit for bit)
    for key, fig in rows[0]["metrics"].items():
        other = rows[1]["metrics"][key]
        assert (fig is None) == (other is None), key
        for field, value in (fig or {}).items():
            if value is None:  # split_sd with one partition
                assert other[field] is None, (key, field)
            elif field == "episode_values":
                np.testing.assert_allclose(other[field], value, rtol=1e-3, atol=1e-3, err_msg=key)
            else:
                assert other[field] == pytest.approx(value, rel=1e-3, abs=1e-4), (key, field)
    m = rows[0]["metrics"]
    for key in ["next_state_error", "explained", "history_gain_h1", "history_gain_h4", "self_error", "self_cmi_h4",
                "self_ratio_h4", "r2_qpos", "r2_qvel", "own_model_error"]:
        assert m[key] is not None and m[key]["low"] < m[key]["high"] and m[key]["episodes"] == 20, key
    assert "| 20 |" in result.output  # the episode count beside the intervals
    # the paired table: the same encoder twice differs by float rounding only, never "separate"
    assert "paired differences" in result.output and len(doc["paired"]) == 1
    assert "not separated" in result.output


def test_cli_markov_says_when_it_cannot_give_intervals_or_a_fair_policy(smoke_run, tmp_path):
    import shutil

    other = tmp_path / "copy-run"
    shutil.copytree(smoke_run, other, ignore=shutil.ignore_patterns("analysis", "snapshot.pt", "tb"))
    result = runner.invoke(app, ["markov", str(smoke_run), "--episodes", "4", "--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    assert "regressor: mlp" in result.output and "mlp fits (latent x fold)" in result.output  # the default
    assert "only 4 episodes: no intervals" in result.output and f"--episodes {MIN_INTERVAL_EPISODES}" in result.output
    row = json.loads((tmp_path / "a" / "markov.json").read_text())["rows"][0]
    assert row["metrics"]["history_gain_h4"]["low"] is None and row["heldout_episodes"] == 4
    assert row["policy"] == f"policy {smoke_run / 'policy.pt'} (deterministic)"  # alone: its own policy
    line = next(x for x in result.output.splitlines() if x.startswith(f"| {smoke_run.name} |"))
    assert "[" not in line  # estimates only in the table row, and why
    assert f"| 4 (no intervals below {MIN_INTERVAL_EPISODES}) |" in line
    # the first checkpoint's policy, asked for by name, drives the rollouts of both: said plainly
    result = runner.invoke(app, ["markov", str(smoke_run), str(other), "--episodes", "4", "--policy", "trained",
                                 "--model", "ridge", "--out", str(tmp_path / "b")])
    assert result.exit_code == 0 and "acts on the latents of the compared encoder" in result.output
    # a policy that is not compared does not warn
    result = runner.invoke(app, ["markov", str(other), "--episodes", "4", "--policy", str(smoke_run),
                                 "--model", "ridge", "--out", str(tmp_path / "c")])
    assert result.exit_code == 0 and "compared encoder" not in result.output
    assert json.loads((tmp_path / "c" / "markov.json").read_text())["rows"][0]["policy"].startswith(f"policy {smoke_run}")


def test_cli_markov_errors(smoke_run, state_run):
    r = runner.invoke(app, ["markov", str(state_run / "encoder.pt")])
    assert r.exit_code == 2 and "no pixel encoder" in r.output
    r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), "--model", "svm"])
    assert r.exit_code == 2 and "'svm'" in r.output
    r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), "--episodes", "2"])
    assert r.exit_code == 2 and "--episodes must be from 3 to 10000, got 2" in r.output
    r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), "--policy", "nowhere"])
    assert r.exit_code == 2 and "--policy nowhere" in r.output
    for args, message in ((["--splits", "0"], "--splits must be from 1 to 100, got 0"), (["--history", "1,x"], "'x' is not a whole number"),
                          (["--history", "0"], "--history must be at least 1, got 0"),
                          (["--workers", "0"], "--workers must be from 1 to 256, got 0"),
                          (["--episodes", "3", "--history", "200"], "--history 200: longer than the shortest")):
        r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), *args])
        assert r.exit_code == 2 and message in r.output and "Traceback" not in r.output, (args, r.output)
        assert len([line for line in r.output.splitlines() if line.startswith("error:")]) == 1


def test_hinge_angles_are_probed_as_cos_and_sin():
    from cody_tools.analysis.markov_run import probe_positions

    rng = np.random.default_rng(6)
    angle = np.cumsum(rng.normal(0, 0.3, 3000))              # a pole that spins many turns
    angle += np.linspace(0, 60, 3000)
    qpos = np.stack([rng.uniform(-1, 1, 3000), angle], axis=1)  # cart (slide), pole (hinge)
    probed = probe_positions(qpos, "cartpole-swingup")
    np.testing.assert_allclose(probed, np.stack([qpos[:, 0], np.cos(angle), np.sin(angle)], axis=1))
    # a latent that sees the pose (what pixels show) reads the probed positions, not the raw angle
    z = np.concatenate([probed, rng.normal(size=(3000, 3))], axis=1)
    eps = np.repeat(np.arange(30), 100)
    assert state_probe(z, {"qpos": probed}, eps)["qpos"] > 0.99
    assert state_probe(z, {"qpos": qpos[:, 1:]}, eps)["qpos"] < 0.5
    walker = np.zeros((5, 9))
    assert probe_positions(walker, "walker-walk").shape == (5, 2 + 7 * 2)  # rootz, rootx slide; 7 hinges
    # positions that do not match the domain's joints: refused, never probed on raw wrapping angles
    with pytest.raises(UsageError, match="state features are unknown"):
        probe_positions(np.zeros((5, 4)), "cartpole-swingup")


def test_the_interval_note_says_what_is_trimmed():
    from cody_tools.analysis.markov_run import interval_note

    note = interval_note(0.05, 50)
    assert "5%-trimmed means" in note and "2 of 50 dropped at each end" in note and "Tukey-McLaughlin" in note
    assert "trimmed" not in interval_note(0.0, 50) and "every figure" in interval_note(0.0, 50)
