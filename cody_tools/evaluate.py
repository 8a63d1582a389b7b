"""Evaluation: mean return of deterministic episodes on a separate environment."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .envs import DMCEnv


def run_episode(env: DMCEnv, act: Callable[[np.ndarray], np.ndarray]) -> float:
    """Return of one episode with ``act(obs) -> action``."""
    step = env.reset()
    total = 0.0
    while not step.last:
        step = env.step(act(step.obs))
        total += step.reward
    return total


def evaluate(env: DMCEnv, act: Callable[[np.ndarray], np.ndarray], episodes: int) -> tuple[float, float]:
    """Mean and standard deviation of the return over ``episodes`` episodes."""
    returns = np.array([run_episode(env, act) for _ in range(episodes)], dtype=np.float64)
    return float(returns.mean()), float(returns.std())
