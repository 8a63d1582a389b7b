"""Episodes: one played to its end, the training loop's deterministic evaluation (mean return on
a separate environment), and the reference policies (random, zero) returns are read against."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .envs import DMCEnv, Step

Act = Callable[[np.ndarray], np.ndarray]


def run_episode(env: DMCEnv, act: Act, on_step: Callable[[Step], None] | None = None) -> float:
    """Return of one episode with ``act(obs) -> action``.

    Args:
        env: the environment; the episode starts with a reset.
        act: maps an observation to an action.
        on_step: called with the reset's step and then with each step's (videos watch with it).
    """
    step = env.reset()
    if on_step is not None:
        on_step(step)
    total = 0.0
    while not step.last:
        step = env.step(act(step.obs))
        total += step.reward
        if on_step is not None:
            on_step(step)
    return total


def evaluate(env: DMCEnv, act: Act, episodes: int,
             first: Callable[[DMCEnv, Act], float] = run_episode) -> tuple[float, float]:
    """Mean and standard deviation of the return over ``episodes`` episodes.

    ``first`` plays the first episode and returns its return: training passes one that records
    it as a video while running the same episode as ``run_episode``.

    Raises:
        ValueError: ``episodes`` below 1.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    returns = [first(env, act)] + [run_episode(env, act) for _ in range(episodes - 1)]
    arr = np.array(returns, dtype=np.float64)
    return float(arr.mean()), float(arr.std())


def reference_act(name: str, low: np.ndarray, high: np.ndarray, seed: int) -> Act:
    """The action function of a reference policy: uniform in [low, high], or all zeros."""
    if name == "zero":
        zero = np.zeros_like(low, dtype=np.float32)
        return lambda obs: zero
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(low, high).astype(np.float32)
