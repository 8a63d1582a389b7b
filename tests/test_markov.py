"""The Markov metrics on a system with a known answer, against plain re-computations, and `cody markov`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.analysis.markov import (markov_gap, markov_gap_interval, normalised_error, prediction_error,
                                        split_episodes, state_probe, transition_rows)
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


def test_interval_brackets_the_value():
    iv = markov_gap_interval(STATES[:, :1], ACTIONS, EPISODES)
    assert iv.low <= iv.value <= iv.high


def test_bad_inputs():
    with pytest.raises(UsageError, match="model"):
        prediction_error(STATES, ACTIONS, EPISODES, model="svm")
    with pytest.raises(UsageError, match="2 episodes"):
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
                                 "--episodes", "4", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "prediction error" in result.output and "ridge" in result.output
    rows = json.loads((out / "markov.json").read_text())
    assert len(rows) == 2 and (out / "markov.png").is_file()
    # the same encoder on the same observations: identical figures
    assert rows[0]["metrics"] == rows[1]["metrics"]
    m = rows[0]["metrics"]
    for key in ["prediction_error", "markov_gap", "r2_qpos", "r2_qvel", "own_model_error"]:
        assert m[key] is not None and m[key]["low"] <= m[key]["value"] <= m[key]["high"], key


def test_cli_markov_errors(smoke_run, state_run):
    r = runner.invoke(app, ["markov", str(state_run / "encoder.pt")])
    assert r.exit_code == 2 and "no pixel encoder" in r.output
    r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), "--model", "svm"])
    assert r.exit_code == 2 and "'svm'" in r.output
    r = runner.invoke(app, ["markov", str(smoke_run / "encoder.pt"), "--episodes", "1"])
    assert r.exit_code == 2 and "episodes" in r.output
