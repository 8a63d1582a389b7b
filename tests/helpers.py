"""Tiny configs shared by the end-to-end tests."""

from __future__ import annotations

import math

import numpy as np

from cody_tools.config import TrainConfig, make_config

EPS32 = float(np.finfo(np.float32).eps)  # 1.19e-7: float32's unit roundoff doubled


def f32_tol(fan_in: int, layers: int = 1) -> float:
    """How far apart two float32 evaluations of one network (or loss) may be, relative to its
    values, when they sum in another order: another batch size, another CPU's kernels, TorchScript
    against eager. Rounding in a reordered sum of n terms grows like sqrt(n) * eps for terms of
    either sign (the random-walk model of float error; the worst case n * eps needs every rounding
    to go one way): 4 of those per layer of fan-in ``fan_in`` at most, through ``layers`` layers.
    A wrong weight, mapping or activation moves the values by orders of magnitude more.

    Args:
        fan_in: the longest sum in the computation (a Linear's inputs, a conv's 3x3xC).
        layers: how many such layers the values pass through (each rounds anew).
    """
    return 4.0 * layers * math.sqrt(fan_in) * EPS32


# float32 tolerances of the networks the tests use (the longest sum, the layers it passes):
# the cody encoder on 84 px, 32 filters (a Linear over 35*35*32 features after 4 convs, then
# LayerNorm), the tiny test nets (8 filters: 35*35*8), the DrQ-v2-shaped external encoder of
# tests/test_external.py (64 px: 25*25*32, then LayerNorm and tanh)
CODY_TOL = f32_tol(35 * 35 * 32, layers=6)
TINY_TOL = f32_tol(35 * 35 * 8, layers=6)
DRQ_TOL = f32_tol(25 * 25 * 32, layers=6)

TINY_NETS = dict(hidden_dim=32, num_filters=8, latent_dim=16, action_hidden_dim=16,
                 transition_hidden_dim=32, action_embed_dim=8)


def tiny_config(method: str = "cody", **overrides) -> TrainConfig:
    """cartpole-swingup, episodes of 80 env steps (10 agent steps), an eval every 2 episodes.

    No evaluation videos unless asked for (``video_every``): tests/test_video.py checks them.
    """
    values = dict(task="cartpole-swingup", method=method, seed=3, steps=320, episode_length=80,
                  init_steps=40, eval_every=160, eval_episodes=1, batch_size=8,
                  replay_capacity=1000, progress=False, video_every=0, **TINY_NETS)
    values.update(overrides)
    return make_config("paper", **values)


def one_line_error(result, *needles: str) -> None:
    """A CLI result is a usage error: exit 2, one line 'error: ...' holding every needle, no traceback."""
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("error: ")
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


class Interrupt(Exception):
    """What ``interrupt_at`` raises to stop a training run mid-way."""


def interrupt_at(step: int):
    """A ``train(callback=...)`` that raises Interrupt once the run reaches env step ``step``."""
    def callback(env_step: int) -> None:
        if env_step >= step:
            raise Interrupt
    return callback


def assert_lockstep_updates(a, batch_a, b, batch_b, seeds, rtol: float, atol: float) -> None:
    """Update agents ``a`` and ``b`` under the same seeds; every metric must agree."""
    import torch

    for seed in seeds:
        torch.manual_seed(seed)
        ma = a.update(batch_a)
        torch.manual_seed(seed)
        mb = b.update(batch_b)
        assert ma.keys() == mb.keys()
        for k in ma:
            torch.testing.assert_close(mb[k], ma[k], rtol=rtol, atol=atol, msg=k)


def save_edited(data: dict, path) -> None:
    """``torch.save`` a checkpoint payload a test has edited, its digest recomputed as a writer would."""
    import torch

    from cody_tools.checkpoints import DIGEST_KEY, payload_digest

    data = {k: v for k, v in data.items() if k != DIGEST_KEY}
    torch.save({**data, DIGEST_KEY: payload_digest(data)}, path)


def wait_until(cond, timeout: float, every: float = 0.1) -> bool:
    """Poll ``cond`` every ``every`` seconds until it is true or ``timeout`` seconds have passed."""
    import time

    end = time.time() + timeout
    while time.time() < end:
        if cond():
            return True
        time.sleep(every)
    return bool(cond())


def run_copy(src, run) -> "Path":
    """A copy of run folder ``src``'s encoder, policy and config at ``run``: what a test writes
    beside it (rollout caches) stays out of the folder it came from."""
    import shutil
    from pathlib import Path

    run = Path(run)
    run.mkdir(parents=True)
    for file in ("encoder.pt", "policy.pt", "config.json"):
        shutil.copy(Path(src) / file, run / file)
    return run


def shipped_copy(name: str, folder) -> "Path":
    """``run_copy`` of the shipped checkpoint ``checkpoints/<name>`` in ``folder``/<name>."""
    from pathlib import Path

    return run_copy(Path(__file__).resolve().parent.parent / "checkpoints" / name, Path(folder) / name)


def saved_replay(run) -> "ReplayBuffer":
    """The replay of run folder ``run``'s snapshot.pt, rebuilt from its episode files."""
    from pathlib import Path

    import numpy as np

    from cody_tools.checkpoints import load_snapshot
    from cody_tools.replay import ReplayBuffer
    from cody_tools.replay_files import EpisodeStore

    state = load_snapshot(Path(run) / "snapshot.pt")["replay"]
    latent_dim = state["current"]["latent"].shape[1] if state["latents"] else 0
    buf = ReplayBuffer(state["capacity"], tuple(state["item_shape"]), np.dtype(state["item_dtype"]),
                       state["action_dim"], state["frame_stack"], latent_dim=latent_dim)
    EpisodeStore(Path(run) / "replay").restore(buf, state)
    return buf
