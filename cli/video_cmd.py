"""`cody video`: an MP4 or GIF of a checkpoint's policy (or random actions) acting."""

from __future__ import annotations

import typer

from cody_tools.video_config import VideoConfig

from .common import add_command, config_command


@config_command(VideoConfig)
def video_command(cfg: VideoConfig) -> None:
    """Render episodes of the checkpoint's policy (deterministic) or of random actions to MP4 or GIF."""
    from cody_tools.video import make_video

    path = make_video(cfg)
    typer.echo(f"video: {path}")


def register(app: typer.Typer) -> None:
    """Add `video` to the app."""
    add_command(app, "video", video_command)
