"""`cody evaluate`: returns of a checkpoint's policy and of the reference policies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.envs import make_env
from cody_tools.episodes import reference_act
from cody_tools.evaluate import EvaluateConfig, policy_returns
from helpers import one_line_error

runner = CliRunner()
SHIPPED_CODY = Path(__file__).resolve().parent.parent / "checkpoints" / "cartpole-balance-cody"


def test_reference_actions():
    low, high = -np.ones(6, np.float32), np.ones(6, np.float32)
    assert not reference_act("zero", low, high, 0)(None).any()
    a, b = reference_act("random", low, high, 3), reference_act("random", low, high, 3)
    draws = np.stack([a(None) for _ in range(200)])
    np.testing.assert_array_equal(draws, np.stack([b(None) for _ in range(200)]))
    assert draws.min() >= -1 and draws.max() <= 1 and draws.std() > 0.5


def test_zero_policy_return_is_the_plain_sum_of_rewards():
    res = policy_returns(EvaluateConfig(task="cartpole-balance", policy="zero", episodes=2, seed=5,
                                        show_progress=False))
    env = make_env("cartpole-balance", seed=5, pixels=False)
    totals = []
    for _ in range(2):
        step, total = env.reset(), 0.0
        while not step.last:
            step = env.step(np.zeros(env.action_dim, np.float32))
            total += step.reward
        totals.append(total)
    assert res.returns == pytest.approx(totals) and res.mean == pytest.approx(np.mean(totals))


def test_the_shipped_policy_beats_random_actions():
    own = policy_returns(EvaluateConfig(str(SHIPPED_CODY), episodes=1, show_progress=False))
    rand = policy_returns(EvaluateConfig(str(SHIPPED_CODY), policy="random", episodes=1, show_progress=False))
    assert own.env_step == 100_000 and own.task == rand.task == "cartpole-balance"
    assert own.mean > 900 > 2 * rand.mean


def test_cli_json_and_errors(tmp_path):
    out = runner.invoke(app, ["evaluate", "--task", "cartpole-balance", "--policy", "zero", "--episodes", "1", "--json"])
    assert out.exit_code == 0, out.output
    data = json.loads(out.stdout[out.stdout.index("{"):])
    assert data["policy"] == "zero" and data["episodes"] == 1 and data["return_mean"] == data["returns"][0]
    one_line_error(runner.invoke(app, ["evaluate"]), "give a checkpoint")
    one_line_error(runner.invoke(app, ["evaluate", "--task", "cartpole-balance"]), "--policy own needs a checkpoint")
    one_line_error(runner.invoke(app, ["evaluate", "--task", "walker-wlk", "--policy", "random"]), "walker-wlk")
    one_line_error(runner.invoke(app, ["evaluate", "--task", "walker-walk", "--policy", "still"]),
                   "--policy must be one of own, random, zero, got 'still'", "own, random, zero")
    one_line_error(runner.invoke(app, ["evaluate", str(tmp_path / "nope")]), "no such file")
    (tmp_path / "run").mkdir()
    one_line_error(runner.invoke(app, ["evaluate", str(tmp_path / "run")]), "not a run folder")
