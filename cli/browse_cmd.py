"""`cody browse`: interactive 3-D latent-space browser in the web browser."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from cody_tools.viewer import BrowseConfig, browse

from .common import handle_errors


@handle_errors
def browse_command(
    checkpoints: List[Path] = typer.Argument(
        ..., help="encoder.pt files (or run folders) of one task; rollouts use the first."),
    host: str = typer.Option("127.0.0.1", help="Address to bind; 0.0.0.0 serves other machines too."),
    port: int = typer.Option(8080, help="Port of the web page."),
    episodes: int = typer.Option(5, help="Episodes to roll out (cached in the first run folder)."),
    policy: Optional[str] = typer.Option(None, help="trained or random (default: trained when policy.pt exists)."),
    projection: str = typer.Option("tsne", help="3-D projection of the latents: tsne or pca."),
    seed: int = typer.Option(0, help="Seed of rollouts and t-SNE."),
    neighbours: int = typer.Option(8, help="Latent-space neighbours shown for a selected step."),
    color: str = typer.Option("reward", help="Initial colouring: reward, step, episode, action or qvel."),
) -> None:
    """Click through a checkpoint's latents in 3-D: frames, neighbours, trajectories, checkpoints."""
    cfg = BrowseConfig(checkpoints=[str(c) for c in checkpoints], host=host, port=port, episodes=episodes,
                       policy=policy, projection=projection, seed=seed, neighbours=neighbours, coloring=color)
    try:
        browse(cfg)  # serving ends on Ctrl-C by itself; this catches one while rolling out
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise typer.Exit(130) from None


def register(app: typer.Typer) -> None:
    """Add `browse` to the app."""
    app.command("browse")(browse_command)
