"""The one place that seeds: Python, NumPy, torch, and the seeds derived for envs and replay."""

from __future__ import annotations

import random

import numpy as np
import torch

# offsets that keep the derived streams apart
_EVAL_ENV_OFFSET = 1_000_003
_REPLAY_OFFSET = 2_000_003


def seed_everything(seed: int) -> None:
    """Seed Python's, NumPy's and torch's global generators."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def derived_seeds(seed: int) -> dict[str, int]:
    """Seeds of the training env, the evaluation env and the replay sampler."""
    return {"train_env": seed, "eval_env": seed + _EVAL_ENV_OFFSET, "replay": seed + _REPLAY_OFFSET}


def rng_state() -> dict:
    """Global generator states, in a form ``torch.load(weights_only=True)`` accepts."""
    py = random.getstate()
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "python": [py[0], list(py[1]), py[2]],
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]),
                  int(np_state[3]), float(np_state[4])],
    }


def set_rng_state(state: dict) -> None:
    """Restore what ``rng_state`` returned."""
    torch.set_rng_state(state["torch"])
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
