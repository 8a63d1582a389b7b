"""Videos of a policy acting, as files: the frames and the writer that `cody video` and the
training loop's evaluation videos share.

Each frame is rendered from the physics through the camera the agent's observations use, at
the video's own size (never the 84x84 observation scaled up), with the episode's step and
return so far drawn in the top-left corner. MP4 files are H.264 (imageio's ffmpeg plugin,
streamed frame by frame); GIFs are written by Pillow.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, TypeVar

from .fileio import atomic_write

if TYPE_CHECKING:  # imported where used: `cody video`'s options read the sizes below without numpy
    import numpy as np

    from .envs import DMCEnv, Step
    from .episodes import Act

__all__ = ["MACROBLOCK", "MAX_SIZE", "MIN_SIZE", "SUFFIXES", "annotate", "record_episode",
           "tensorboard_can_show_videos", "write_video"]

SUFFIXES = (".mp4", ".gif")
# H.264 codes 16x16 macroblocks: other sizes would be padded or rescaled by the encoder
MIN_SIZE, MAX_SIZE, MACROBLOCK = 16, 1024, 16

Write = Callable[["np.ndarray"], None]
T = TypeVar("T")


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
    import numpy as np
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

    The episode is exactly ``episodes.run_episode``'s (same actions, same return); the frames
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
    from .episodes import run_episode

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
