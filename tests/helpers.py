"""Tiny configs shared by the end-to-end tests."""

from __future__ import annotations

from cody_tools.config import TrainConfig, make_config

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
