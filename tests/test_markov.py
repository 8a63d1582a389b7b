"""The Markov metrics on a system with a known answer, against plain re-computations, and `cody markov`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.analysis.markov import (RIDGE_ALPHAS, episodes_for, markov_gap, markov_gap_interval, mlp_grouped,
                                        normalised_error, prediction_error, ridge_grouped, split_episodes,
                                        state_probe, transition_rows)
from cody_tools.analysis.markov_run import error_bar, markov_png
from cody_tools.errors import UsageError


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


def test_split_is_by_episode_and_rows_stay_inside_episodes():
    train, test = split_episodes(EPISODES, seed=0)
    assert len(test) == 3 and len(train) == 7 and not set(train) & set(test)
    rows = transition_rows(EPISODES, history=2)
    # row t is used with t-2 .. t+1: all four in the same episode
    for k in (-2, -1, 1):
        assert np.all(EPISODES[rows + k] == EPISODES[rows])
    assert len(rows) == 10 * (200 - 3)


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


def test_intervals_need_five_held_out_episodes():
    states, actions, eps = point_mass(episodes=30, steps=100)
    iv = markov_gap_interval(states[:, :1], actions, eps)
    assert iv.episodes == 10 and iv.low < iv.high and iv.median is not None
    assert iv.low <= iv.value <= iv.high  # the position-only gap is well inside its interval
    # 10 episodes hold out 3: resampling 3 values is no interval, so there is none
    few = markov_gap_interval(STATES[:, :1], ACTIONS, EPISODES)
    assert few.episodes == 3 and few.low is None and few.high is None and few.median is None
    assert few.value == pytest.approx(markov_gap(STATES[:, :1], ACTIONS, EPISODES))
    assert episodes_for(5) == 14 and len(split_episodes(np.arange(14))[1]) == 5
    assert len(split_episodes(np.arange(13))[1]) == 4 and len(split_episodes(np.arange(30))[1]) == 10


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
    assert ridge_grouped(x, y, groups).alpha == ridge_grouped(x2, y2, g2).alpha == max(RIDGE_ALPHAS)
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


def test_error_bars_are_clipped_where_the_estimate_lies_outside_its_interval(tmp_path):
    skewed = {"value": 1.0, "low": 1.2, "high": 1.5, "median": 1.3, "episodes": 10}
    assert error_bar(skewed) == (0.0, pytest.approx(0.5))
    assert error_bar({"value": 0.2, "low": None, "high": None, "median": None, "episodes": 3}) == (0.0, 0.0)
    metrics = {k: dict(skewed) for k in ("prediction_error", "markov_gap", "r2_qpos", "r2_qvel", "own_model_error")}
    row = {"checkpoint": "a/encoder.pt", "method": "cody", "metrics": metrics, "model": "ridge",
           "heldout_episodes": 10}
    assert markov_png([row], tmp_path / "m.png").is_file()  # negative lengths would raise in matplotlib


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
                                 "--episodes", "15", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "prediction error" in result.output and "ridge" in result.output
    # two checkpoints compared: random actions, so that neither encoder drives the rollouts
    assert "rollouts: 15 episodes of random actions" in result.output and "warning" not in result.output
    rows = json.loads((out / "markov.json").read_text())
    assert len(rows) == 2 and (out / "markov.png").is_file()
    assert rows[0]["policy"] == "random actions" and rows[0]["heldout_episodes"] == 5
    # the same encoder on the same observations: the same figures (its latents come once from the
    # rollout, once re-encoded in other batches, so they agree to float rounding, not bit for bit)
    for key, fig in rows[0]["metrics"].items():
        other = rows[1]["metrics"][key]
        assert (fig is None) == (other is None), key
        for field, value in (fig or {}).items():
            assert other[field] == pytest.approx(value, rel=1e-3, abs=1e-4), (key, field)
    m = rows[0]["metrics"]
    for key in ["prediction_error", "markov_gap", "r2_qpos", "r2_qvel", "own_model_error"]:
        assert m[key] is not None and m[key]["low"] < m[key]["high"] and m[key]["episodes"] == 5, key
    assert "| 5 |" in result.output  # the held-out count beside the intervals


def test_cli_markov_says_when_it_cannot_give_intervals_or_a_fair_policy(smoke_run, tmp_path):
    import shutil

    other = tmp_path / "copy-run"
    shutil.copytree(smoke_run, other, ignore=shutil.ignore_patterns("analysis", "snapshot.pt", "tb"))
    result = runner.invoke(app, ["markov", str(smoke_run), "--episodes", "4", "--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    assert "only 1 held-out episode of 4: no intervals" in result.output and "--episodes 14" in result.output
    row = json.loads((tmp_path / "a" / "markov.json").read_text())[0]
    assert row["metrics"]["markov_gap"]["low"] is None and row["heldout_episodes"] == 1
    assert row["policy"] == f"policy {smoke_run / 'policy.pt'} (deterministic)"  # alone: its own policy
    assert "[" not in result.output.split("\n")[2]  # estimates only in the table row
    # the first checkpoint's policy, asked for by name, drives the rollouts of both: said plainly
    result = runner.invoke(app, ["markov", str(smoke_run), str(other), "--episodes", "4", "--policy", "trained",
                                 "--out", str(tmp_path / "b")])
    assert result.exit_code == 0 and "acts on the latents of the compared encoder" in result.output
    # a policy that is not compared does not warn
    result = runner.invoke(app, ["markov", str(other), "--episodes", "4", "--policy", str(smoke_run),
                                 "--out", str(tmp_path / "c")])
    assert result.exit_code == 0 and "compared encoder" not in result.output
    assert json.loads((tmp_path / "c" / "markov.json").read_text())[0]["policy"].startswith(f"policy {smoke_run}")


def test_cli_markov_errors(smoke_run, state_run):
    r = runner.invoke(app, ["markov", str(state_run / "encoder.pt")])
    assert r.exit_code == 2 and "no pixel encoder" in r.output
    r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), "--model", "svm"])
    assert r.exit_code == 2 and "'svm'" in r.output
    r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), "--episodes", "2"])
    assert r.exit_code == 2 and "episodes must be at least 3" in r.output
    r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), "--policy", "nowhere"])
    assert r.exit_code == 2 and "--policy nowhere" in r.output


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
