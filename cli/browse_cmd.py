"""`cody browse`: interactive 3-D latent-space browser in the web browser."""

from __future__ import annotations

import typer

from cody_tools.viewer.config import BrowseConfig

from .common import add_command, config_command


@config_command(BrowseConfig)
def browse_command(cfg: BrowseConfig) -> None:
    """Click through a checkpoint's latents in 3-D: frames, neighbours, trajectories; two checkpoints side by side."""
    from cody_tools.viewer.serve import browse

    try:
        browse(cfg)  # serving ends on Ctrl-C by itself; this catches one while rolling out
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise typer.Exit(130) from None


def register(app: typer.Typer) -> None:
    """Add `browse` to the app."""
    add_command(app, "browse", browse_command)
