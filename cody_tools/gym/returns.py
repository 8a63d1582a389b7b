"""Returns of deterministic episodes of any agent on a Gymnasium env (SB3's ``predict`` or a function)."""

from __future__ import annotations

from typing import Any, Callable

import gymnasium
import numpy as np


def _act(agent: Any) -> Callable[[np.ndarray], np.ndarray]:
    """``obs -> action``: an SB3-style agent (``predict(obs, deterministic=True)``) or a function."""
    if hasattr(agent, "predict"):
        return lambda obs: agent.predict(obs, deterministic=True)[0]
    return agent


def episode_returns(env: gymnasium.Env, agent: Any, episodes: int, *, seed: int | None = None) -> list[float]:
    """Play ``episodes`` whole episodes, one after another, and return their returns.

    Like the toolkit's own evaluation: the first reset takes ``seed`` (None continues the env's
    stream, so a second call sees new initial states), each later episode starts with a plain reset.

    Args:
        env: A single (not vector) env.
        agent: An object with SB3's ``predict(obs, deterministic=True) -> (action, state)``, or a
            function ``obs -> action``.
        episodes: How many, >= 1.
        seed: Seed of the first reset.

    Raises:
        ValueError: ``episodes`` below 1.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    act, out = _act(agent), []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed if i == 0 else None)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        out.append(total)
    return out
