"""Videos of a policy acting: `cody video`, and the evaluation videos that training writes.

Each frame is rendered from the physics through the camera the agent's observations use, at
the video's own size (never the 84x84 observation scaled up), with the episode's step and
return so far drawn in the top-left corner. MP4 files are H.264 (imageio's ffmpeg plugin,
streamed frame by frame); GIFs are written by Pillow.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, TypeVar

import numpy as np

from .checkpoints import ENCODER_FORMAT, POLICY_FORMAT, checkpoint_format, load_encoder, load_policy
from .envs import DMCEnv, Step, make_env
from .errors import UsageError
from .evaluate import Act, reference_act, run_episode
from .fileio import atomic_write
from .options import option
from .progress import StepProgress
from .runs import ENCODER, POLICY, VIDEOS

__all__ = ["MACROBLOCK", "MAX_SIZE", "MIN_SIZE", "POLICIES", "SUFFIXES", "VideoConfig", "annotate",
           "default_out", "make_video", "record_episode", "resolve_checkpoint",
           "tensorboard_can_show_videos", "write_video"]

POLICIES = ("own", "random")
SUFFIXES = (".mp4", ".gif")
# H.264 codes 16x16 macroblocks: other sizes would be padded or rescaled by the encoder
MIN_SIZE, MAX_SIZE, MACROBLOCK = 16, 1024, 16

Write = Callable[[np.ndarray], None]
T = TypeVar("T")


@dataclass
class VideoConfig:
    """Options of ``make_video`` (and `cody video`)."""

    checkpoint: str = option(..., "policy.pt, encoder.pt, or the run folder holding them.", argument=True)
    episodes: int = option(1, "Episodes to render, one after the other in one video.")
    policy: str = option("own", "own: the checkpoint's policy.pt, deterministic actions; random: uniform random actions.")
    out: str | None = option(None, "Video file, .mp4 (H.264) or .gif (default: <run folder>/videos/agent.mp4; random.mp4 with --policy random).")
    fps: int = option(30, "Frames per second of the video.")
    size: int = option(256, f"Frame height and width in pixels: a multiple of {MACROBLOCK} from {MIN_SIZE} to {MAX_SIZE}.")
    seed: int = option(0, "Seed of the environment (initial states) and of random actions.")
    show_progress: bool = option(True, "Show progress over episodes on stderr.", cli=False)

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        for name in ("episodes", "fps"):
            if getattr(self, name) < 1:
                raise UsageError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not (MIN_SIZE <= self.size <= MAX_SIZE and self.size % MACROBLOCK == 0):
            raise UsageError(f"size must be a multiple of {MACROBLOCK} from {MIN_SIZE} to {MAX_SIZE} "
                             f"(H.264 codes {MACROBLOCK}x{MACROBLOCK} blocks), got {self.size}")
        if self.policy not in POLICIES:
            raise UsageError(f"unknown policy '{self.policy}'; choose one of: {', '.join(POLICIES)}")
        if self.out is not None and Path(self.out).suffix.lower() not in SUFFIXES:
            raise UsageError(f"--out {self.out}: a video file must end in {' or '.join(SUFFIXES)}")
        if not Path(self.checkpoint).exists():
            raise UsageError(f"{self.checkpoint}: no such file or folder")


# frames -----------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=max(8, size // 18))
    except TypeError:  # Pillow < 10.1: the fixed bitmap font only
        return ImageFont.load_default()


def annotate(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` (uint8, H x W x 3) with ``text`` in white on a black box in the top-left corner."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    pad = max(1, frame.shape[0] // 64)
    font = _font(frame.shape[0])
    left, top, right, bottom = draw.textbbox((2 * pad, 2 * pad), text, font=font)
    draw.rectangle((left - pad, top - pad, right + pad, bottom + pad), fill=(0, 0, 0))
    draw.text((2 * pad, 2 * pad), text, fill=(255, 255, 255), font=font)
    return np.asarray(image)


def record_episode(env: DMCEnv, act: Act, size: int, write: Write, label: str = "") -> float:
    """Play one episode with ``act(obs) -> action`` and pass each of its frames to ``write``.

    The episode is exactly ``evaluate.run_episode``'s (same actions, same return); the frames
    are extra renders of the same physics through the observation camera at ``size`` x
    ``size``: one after the reset, then one after each agent step, so an episode gives
    ``1 + episode_length / action_repeat`` frames. Each shows ``label``, the agent step and the
    return so far.

    Args:
        env: the environment (pixel or state mode); ``size`` must fit its framebuffer
            (``make_env(render_size=...)`` above 480).
        act: maps an observation to an action.
        size: frame height and width in pixels.
        write: receives uint8 ``(size, size, 3)`` frames in order.
        label: text put before the step, e.g. ``"episode 2/3  "``.

    Returns:
        The episode's return.
    """
    total = 0.0

    def on_step(step: Step) -> None:
        nonlocal total
        total += step.reward
        write(annotate(env.render(size), f"{label}step {step.step}  return {total:.1f}"))

    return run_episode(env, act, on_step)


# files ------------------------------------------------------------------------------------------
def _write_mp4(tmp: str, fps: int, produce: Callable[[Write], T]) -> T:
    import imageio.v3 as iio

    # the temporary name ends in .tmp: name the container for imageio and ffmpeg both
    with iio.imopen(tmp, "w", plugin="FFMPEG", extension=".mp4", legacy_mode=True) as file:
        writer = file.legacy_get_writer(fps=fps, codec="libx264", pixelformat="yuv420p",
                                        macro_block_size=MACROBLOCK, output_params=["-f", "mp4"])
        try:
            return produce(writer.append_data)
        finally:
            writer.close()


def _write_gif(tmp: str, fps: int, produce: Callable[[Write], T]) -> T:
    from PIL import Image

    frames: list[Image.Image] = []  # paletted as the GIF stores them: a third of RGB's memory
    result = produce(lambda f: frames.append(Image.fromarray(f).convert("P", palette=Image.Palette.ADAPTIVE)))
    if not frames:
        raise ValueError("no frames to write")
    frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=1000 / fps, loop=0)
    return result


def write_video(path: str | os.PathLike, fps: int, produce: Callable[[Write], T]) -> T:
    """Write the frames that ``produce(write)`` passes to ``write`` as a video file, atomically.

    The format follows the suffix: ``.mp4`` streams each frame to ffmpeg (H.264, yuv420p) as it
    comes, ``.gif`` keeps the (paletted) frames until the end. Frame sides must be multiples of
    16 for MP4. A failure leaves no file behind (nor any earlier one at ``path`` changed).

    Returns:
        What ``produce`` returned.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{path}: a video file must end in {' or '.join(SUFFIXES)}")
    encode = _write_mp4 if suffix == ".mp4" else _write_gif
    result: list[T] = []
    atomic_write(path, lambda tmp: result.append(encode(tmp, fps, produce)))
    return result[0]


def tensorboard_can_show_videos() -> bool:
    """Whether ``SummaryWriter.add_video`` works here: torch encodes the video with moviepy 1.x."""
    try:
        import moviepy.editor  # noqa: F401
    except Exception:  # not installed, or moviepy 2, which has no editor module
        return False
    return True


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
        meta = (load_policy(source) if source == own else load_encoder(source)).meta
    out = Path(cfg.out) if cfg.out else default_out(source, cfg.policy)
    c = meta["config"]
    env = make_env(meta["task"], seed=cfg.seed, pixels=meta["arch"]["type"] != "identity",
                   frame_stack=c["frame_stack"], image_size=c["image_size"], action_repeat=c["action_repeat"],
                   episode_length=c["episode_length"], render_size=cfg.size)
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
