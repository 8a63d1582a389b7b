"""`cody train`: parse options into a TrainCommand and call cody_tools.train.run_train."""

from __future__ import annotations

import typer

from cody_tools import runs
from cody_tools.config import PRESET_NOTES
from cody_tools.train_command import TrainCommand

from .common import add_command, config_command, exit_stopped


@config_command(TrainCommand, train_options=("task", "method", "seed", "steps", "device"))
def train_command(cfg: TrainCommand) -> None:
    """Train an agent from pixels and write its run folder (encoder.pt, policy.pt, logs)."""
    from cody_tools.train import run_train

    result = run_train(cfg)
    if result.stopped:
        exit_stopped(f"{result.run_dir}: stopped at env step {result.env_step:,} of {result.steps:,} "
                     f"({result.stopped}), snapshot written in {result.snapshot_s:.1f} s")
    ret = "n/a" if result.eval_return is None else f"{result.eval_return:.1f}"
    typer.echo(f"done: {result.env_step} env steps, last eval return {ret}")
    typer.echo(f"encoder checkpoint: {result.encoder_path}")
    typer.echo(f"policy checkpoint:  {result.policy_path}")
    typer.echo(f"logs: {result.run_dir / runs.TRAIN_CSV}, {result.run_dir / runs.EVAL_CSV}, "
               f"tensorboard --logdir {runs.tb_dir(result.run_dir)}")
    if not cfg.resume and cfg.preset in PRESET_NOTES:
        typer.echo(PRESET_NOTES[cfg.preset])


def register(app: typer.Typer) -> None:
    """Add `train` to the app."""
    add_command(app, "train", train_command)
