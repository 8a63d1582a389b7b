"""`cody train`: parse options into a TrainConfig and call cody_tools.train."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from cody_tools.config import TrainConfig, make_config
from cody_tools.methods import METHODS
from cody_tools.train import train

from .common import handle_errors, with_config_options

_EXPLICIT = ("task", "method", "seed", "steps", "device")


@with_config_options(TrainConfig, skip=_EXPLICIT)
@handle_errors
def train_command(
    task: str = typer.Option("cartpole-swingup", help="Task name, e.g. walker-walk."),
    method: str = typer.Option("cody", help=", ".join(METHODS) + " (docs/training.md, Methods)."),
    seed: int = typer.Option(1, help="Random seed."),
    steps: Optional[int] = typer.Option(None, help="Environment steps to train (default: the preset's)."),
    preset: str = typer.Option("paper", help="paper (the paper's budget), cpu (about an hour on 2 CPU cores) or smoke (minutes on a CPU)."),
    run_dir: Optional[Path] = typer.Option(None, help="Run folder (default: checkpoints/<task>-<method>-seed<N>)."),
    device: str = typer.Option("auto", help="auto, cpu or cuda."),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run from its snapshot."),
    force: bool = typer.Option(False, "--force", help="Replace an existing run folder."),
    **overrides: Any,
) -> None:
    """Train an agent from pixels and write its run folder (encoder.pt, policy.pt, logs)."""
    cfg = make_config(preset, task=task, method=method, seed=seed, steps=steps, device=device, **overrides)
    result = train(cfg, run_dir, resume=resume, force=force)
    ret = "n/a" if result.eval_return is None else f"{result.eval_return:.1f}"
    typer.echo(f"done: {result.env_step} env steps, last eval return {ret}")
    typer.echo(f"encoder checkpoint: {result.encoder_path}")
    typer.echo(f"policy checkpoint:  {result.policy_path}")
    typer.echo(f"logs: {result.run_dir / 'train.csv'}, {result.run_dir / 'eval.csv'}, "
               f"tensorboard --logdir {result.run_dir / 'tb'}")


def register(app: typer.Typer) -> None:
    """Add `train` to the app."""
    app.command("train")(train_command)
