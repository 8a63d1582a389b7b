"""`cody tsne`: t-SNE map of a checkpoint's latents, snapped onto a grid of frames."""

from __future__ import annotations

import typer

from cody_tools.analysis.tsne_config import TsneConfig

from .common import add_command, config_command


@config_command(TsneConfig)
def tsne_command(cfg: TsneConfig) -> None:
    """Embed rollout latents with t-SNE and draw each point's frame in its optimal grid cell."""
    from cody_tools.analysis.tsne import run_tsne

    result = run_tsne(cfg)
    typer.echo(f"{result.points} points on a {result.rows}x{result.cols} grid")
    typer.echo(f"grid picture:  {result.grid_png}")
    typer.echo(f"scatter plot:  {result.scatter_png}")
    typer.echo(f"data:          {result.npz}")


def register(app: typer.Typer) -> None:
    """Add `tsne` to the app."""
    add_command(app, "tsne", tsne_command)
