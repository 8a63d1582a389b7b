"""A real agent of another library: Stable-Baselines3's SAC learns on the shipped CoDy encoder, frozen.

Why this check is robust: the untrained SAC acts almost constantly, so the pole keeps hanging and
its deterministic return over a 1000-step episode stays near zero (3 to 21 per episode on seeds
0-3, measured while writing this test). After 400 agent steps (100 of random actions, then 4
gradient steps each: updates on 50-d latents are cheap next to rendering) the policy swings the
pole up part of the time: the mean over two episodes rose by 159 and 251 on seeds 1 and 2 with
this test's evaluation states, by 198, 258 and 198 on seeds 1-3 with others. The test asks for a
rise of more than 60: 2.6 times below the smallest rise seen, and several times the untrained
return. The seed is fixed and it runs on one CPU thread. SB3's default hyperparameters (learning
rate 3e-4, one gradient step per env step, initial entropy coefficient 1) do not learn measurably
in so few steps: the return fell on seeds 0 and 1 (11.7 -> 0.0, 6.5 -> 2.0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("gymnasium")
sb3 = pytest.importorskip("stable_baselines3", reason="pip install -e '.[sb3]' (make test installs it)")

import cody_tools.gym as cg  # noqa: E402
from cody_tools import load_encoder  # noqa: E402

SHIPPED = Path(__file__).resolve().parent.parent / "checkpoints" / "cartpole-balance-cody"
SWINGUP = "cody/cartpole-swingup-v0"
SEED, EVAL_SEED, STEPS = 1, 1_000_004, 400


@pytest.mark.slow
def test_sb3_sac_learns_cartpole_swingup_on_the_frozen_shipped_encoder(one_thread, tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))  # SB3 makes its logger's folder in /tmp otherwise
    encoder = load_encoder(SHIPPED / "encoder.pt")
    weights = {k: v.clone() for k, v in encoder.encoder.state_dict().items()}
    env, eval_env = cg.make(SWINGUP, encoder=encoder), cg.make(SWINGUP, encoder=encoder)
    try:
        model = sb3.SAC("MlpPolicy", env, seed=SEED, learning_starts=100, learning_rate=1e-3, gradient_steps=4,
                        ent_coef="auto_0.1", buffer_size=STEPS, device="cpu")
        before = cg.episode_returns(eval_env, model, 2, seed=EVAL_SEED)
        model.learn(STEPS)
        after = cg.episode_returns(eval_env, model, 2, seed=EVAL_SEED)
    finally:
        env.close()
        eval_env.close()
    assert model.num_timesteps == STEPS and model.replay_buffer.observations.shape[-1] == 50
    assert np.mean(after) > np.mean(before) + 60, (before, after)
    for k, v in encoder.encoder.state_dict().items():  # frozen: SB3 trained only its own heads
        assert torch.equal(v, weights[k]), k
