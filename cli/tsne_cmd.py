"""`cody tsne`: t-SNE map of a checkpoint's latents, snapped onto a grid of frames."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cody_tools.analysis.coloring import COLORINGS
from cody_tools.analysis.tsne import TsneConfig, run_tsne

from .common import handle_errors


@handle_errors
def tsne_command(
    checkpoint: Path = typer.Argument(..., help="encoder.pt, or the run folder holding it."),
    episodes: int = typer.Option(5, help="Episodes to roll out (cached in the run folder)."),
    points: int = typer.Option(600, help="Steps sampled evenly from the rollouts."),
    grid: str = typer.Option("30x20", help="Grid as ROWSxCOLS; needs at least --points cells."),
    perplexity: float = typer.Option(30.0, help="t-SNE perplexity."),
    seed: int = typer.Option(0, help="Seed of rollouts and t-SNE."),
    color: str = typer.Option("reward", help="Scatter colouring: " + ", ".join(COLORINGS) + "."),
    out: Optional[Path] = typer.Option(None, help="Output folder (default: <run folder>/analysis)."),
    policy: Optional[str] = typer.Option(None, help="trained or random (default: trained when policy.pt exists)."),
    cell_px: int = typer.Option(48, help="Thumbnail size of each grid cell in pixels."),
) -> None:
    """Embed rollout latents with t-SNE and draw each point's frame in its optimal grid cell."""
    cfg = TsneConfig(checkpoint=str(checkpoint), episodes=episodes, points=points, grid=grid,
                     perplexity=perplexity, seed=seed, color=color, out=str(out) if out else None,
                     policy=policy, cell_px=cell_px)
    result = run_tsne(cfg)
    typer.echo(f"{result.points} points on a {result.rows}x{result.cols} grid")
    typer.echo(f"grid picture:  {result.grid_png}")
    typer.echo(f"scatter plot:  {result.scatter_png}")
    typer.echo(f"data:          {result.npz}")


def register(app: typer.Typer) -> None:
    """Add `tsne` to the app."""
    app.command("tsne")(tsne_command)
