"""`cody transfer`: freeze a trained encoder and learn a new task on it, against a scratch baseline."""

from __future__ import annotations

import typer

from cody_tools.config import PRESET_NOTES
from cody_tools.transfer_config import PAPER_PAIRS, TransferConfig

from .common import add_command, config_command, exit_stopped

# set by the transfer itself: the tasks, the seed and budget, the source encoder and its shape
_SET_BY_TRANSFER = ("task", "method", "seed", "steps", "progress", "encoder_init", "freeze_encoder",
                    "latent_dim", "num_filters", "frame_stack", "image_size")


@config_command(TransferConfig, train_options=_SET_BY_TRANSFER)
def transfer_command(cfg: TransferConfig) -> None:
    """Learn dst with the src encoder frozen, and a baseline (pixel-sac) from scratch with the same budget.

    The paper's pairs: PAIRS. Any training-config field (e.g. --eval-every, --batch-size, --amp)
    applies to both agents.
    """
    from cody_tools.transfer import run_transfer

    result = run_transfer(cfg)
    if result.stopped:
        arm = result.stopped
        exit_stopped(f"{arm.run_dir}: stopped at env step {arm.env_step:,} of {arm.steps:,} ({arm.stopped}), "
                     f"snapshot written in {arm.snapshot_s:.1f} s")
    typer.echo(result.summary)
    typer.echo(f"curves: {result.plot}")
    typer.echo(f"runs:   {result.run_dir}")
    if cfg.preset in PRESET_NOTES:
        typer.echo(PRESET_NOTES[cfg.preset])


transfer_command.__doc__ = transfer_command.__doc__.replace(
    "PAIRS", ", ".join(f"{a} -> {b}" for a, b in PAPER_PAIRS))


def register(app: typer.Typer) -> None:
    """Add `transfer` to the app."""
    add_command(app, "transfer", transfer_command)
