"""`cody video`: a video of a checkpoint's policy acting (or of random actions) on its task.

The frames and the file writer are ``media.py``'s, shared with the training loop's evaluation
videos.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from .checkpoints import ENCODER_FORMAT, POLICY_FORMAT, checkpoint_format
from .encoders import load_policy, open_encoder
from .envs import env_for_checkpoint
from .episodes import Act, reference_act
from .errors import UsageError
from .media import MACROBLOCK, MAX_SIZE, MIN_SIZE, SUFFIXES, Write, record_episode, write_video
from .options import SEED, check_fields, option
from .progress import StepProgress
from .runs import ENCODER, POLICY, VIDEOS

__all__ = ["POLICIES", "VideoConfig", "default_out", "make_video", "resolve_checkpoint"]

POLICIES = ("own", "random")


@dataclass
class VideoConfig:
    """Options of ``make_video`` (and `cody video`)."""

    checkpoint: str = option(..., "policy.pt, encoder.pt, or the run folder holding them.", argument=True,
                             path="in")
    episodes: int = option(1, "Episodes to render, one after the other in one video.", low=1, high=1000)
    policy: str = option("own", "own: the checkpoint's policy.pt, deterministic actions; random: uniform random actions.",
                         choices=lambda: POLICIES)
    out: str | None = option(None, "Video file, .mp4 (H.264) or .gif (default: <run folder>/videos/agent.mp4; random.mp4 with --policy random).", path="out")
    fps: int = option(30, "Frames per second of the video.", low=1, high=240)
    size: int = option(256, f"Frame height and width in pixels: a multiple of {MACROBLOCK} from {MIN_SIZE} to {MAX_SIZE}.",
                      check=lambda size: check_size(size))
    seed: int = option(0, "Seed of the environment (initial states) and of random actions.", **SEED)
    show_progress: bool = option(True, "Show progress over episodes on stderr.", cli=False)

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        check_fields(self)  # episodes, fps, size, policy, checkpoint: each field's rule
        if self.out is not None and Path(self.out).suffix.lower() not in SUFFIXES:
            raise UsageError(f"--out {self.out}: a video file must end in {' or '.join(SUFFIXES)}")


def check_size(size: int) -> None:
    """Refuse a frame size that H.264 cannot code whole."""
    if not (MIN_SIZE <= size <= MAX_SIZE and size % MACROBLOCK == 0):
        raise UsageError(f"--size must be a multiple of {MACROBLOCK} from {MIN_SIZE} to {MAX_SIZE} "
                         f"(H.264 codes {MACROBLOCK}x{MACROBLOCK} blocks), got {size}")


# the command ------------------------------------------------------------------------------------
def resolve_checkpoint(path: str | os.PathLike) -> tuple[Path, Path | None]:
    """The checkpoint that describes the task, and the policy.pt that can act on it (or None).

    ``path`` is a policy.pt (both), an encoder.pt (itself, and the policy.pt beside it when
    there is one) or a run folder (its policy.pt, else its encoder.pt).

    Raises:
        UsageError: a folder without either file, or a snapshot.pt.
        CheckpointError: a file that is not a cody checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        if (path / POLICY).is_file():
            return path / POLICY, path / POLICY
        if (path / ENCODER).is_file():
            return path / ENCODER, None
        raise UsageError(f"{path}: not a run folder (it holds neither {POLICY} nor {ENCODER})")
    kind = checkpoint_format(path)
    if kind == POLICY_FORMAT:
        return path, path
    if kind == ENCODER_FORMAT:
        beside = path.parent / POLICY
        return path, beside if beside.is_file() else None
    raise UsageError(f"{path}: is a '{kind}' file; pass a {POLICY}, an {ENCODER} or a run folder")


def default_out(source: Path, policy: str) -> Path:
    """``<run folder>/videos/agent.mp4`` (the checkpoint's own policy) or ``.../random.mp4``."""
    return source.parent / VIDEOS / ("agent.mp4" if policy == "own" else "random.mp4")


def make_video(cfg: VideoConfig) -> Path:
    """Render episodes of a checkpoint's task, acted by its policy or at random, to a video.

    The environment is the checkpoint's (task, action repeat, episode length, frame stack,
    observation size), seeded with ``cfg.seed``; episodes follow each other in one file, each
    ``1 + episode_length / action_repeat`` frames. The own policy acts deterministically on the
    observation it was trained on: stacked pixels, or the state vector for state-sac (whose
    video is rendered all the same). Episode returns are said on stderr with the progress.

    Returns:
        The video's path (default ``<run folder>/videos/agent.mp4``).

    Raises:
        UsageError: a bad option, a path that is no checkpoint or run folder, or ``own`` without
            a policy.pt. CheckpointError: a damaged or foreign file.
    """
    cfg.validate()
    source, own = resolve_checkpoint(cfg.checkpoint)
    policy = None
    if cfg.policy == "own":
        if own is None:
            raise UsageError(f"{source} has no {POLICY} beside it to act with; use --policy random")
        policy = load_policy(own)
        meta = policy.meta
    else:
        meta = (load_policy(source) if source == own else open_encoder(source)).meta
    out = Path(cfg.out) if cfg.out else default_out(source, cfg.policy)
    env = env_for_checkpoint(meta, seed=cfg.seed, pixels=meta["arch"]["type"] != "identity", render_size=cfg.size)
    if policy is not None and tuple(policy.meta["obs_shape"]) != env.obs_shape:
        env.close()
        raise UsageError(f"{own}: the policy acts on observations {tuple(policy.meta['obs_shape'])}, "
                         f"its config makes {env.obs_shape}")
    if policy is not None:
        act: Act = lambda obs: policy.act(obs, deterministic=True)  # noqa: E731
    else:
        act = reference_act("random", env.action_low, env.action_high, cfg.seed)

    with env, StepProgress(cfg.episodes, description="video (episodes)", enabled=cfg.show_progress,
                           training=False) as bar:
        def produce(write: Write) -> None:
            for ep in range(cfg.episodes):
                label = f"episode {ep + 1}/{cfg.episodes}  " if cfg.episodes > 1 else ""
                ret = record_episode(env, act, cfg.size, write, label)
                if cfg.show_progress:
                    bar.note(f"episode {ep + 1}: return {ret:.1f}")
                bar.update(ep + 1)

        write_video(out, cfg.fps, produce)
    return out
