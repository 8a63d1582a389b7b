"""Per-step values the tools colour points by: reward, step, episode, |action|, |qvel|."""

from __future__ import annotations

import numpy as np

from ..errors import UsageError
from .rollouts import Rollouts

COLORINGS = ("reward", "step", "episode", "action", "qvel")
LABELS = {"reward": "reward", "step": "step in episode", "episode": "episode",
          "action": "|action|", "qvel": "|qvel| (joint speed)"}

def color_values(rollouts: Rollouts, coloring: str) -> np.ndarray:
    """One float per step for a colouring.

    Raises:
        UsageError: an unknown colouring.
    """
    if coloring == "reward":
        return rollouts.rewards.astype(np.float64)
    if coloring == "step":
        return rollouts.steps.astype(np.float64)
    if coloring == "episode":
        return rollouts.episodes.astype(np.float64)
    if coloring == "action":
        return np.linalg.norm(rollouts.actions.astype(np.float64), axis=1)
    if coloring == "qvel":
        return np.linalg.norm(rollouts.qvel.astype(np.float64), axis=1)
    raise UsageError(f"unknown colouring '{coloring}'; choose one of: {', '.join(COLORINGS)}")
