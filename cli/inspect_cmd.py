"""`cody inspect`: what a checkpoint, run folder or external encoder is."""

from __future__ import annotations

from pathlib import Path

import typer


from .common import add_command, handle_errors


@handle_errors
def inspect_command(path: Path = typer.Argument(..., help="encoder.pt, policy.pt, snapshot.pt, a run folder, "
                                                "or an external encoder (its .json sidecar or .pt)")) -> None:
    """Print what a checkpoint or an external encoder is: kind, task, observation, latent size, source."""
    from cody_tools.inspection import describe

    lines = describe(path)
    width = max(len(k) for k, _ in lines)
    for key, value in lines:
        typer.echo(f"{key:<{width}}  {value}")


def register(app: typer.Typer) -> None:
    """Add `inspect` to the app."""
    add_command(app, "inspect", inspect_command)
