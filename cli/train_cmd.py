"""`cody train`: parse options into a TrainConfig and call cody_tools.train."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Optional

import typer

from cody_tools import runs
from cody_tools.config import PRESET_NOTES, PRESETS, TrainConfig, make_config
from cody_tools.envs import get_task
from cody_tools.train import RESUMABLE_FIELDS, resume_config, train

from .common import handle_errors, with_config_options

_EXPLICIT = ("task", "method", "seed", "steps", "device")
_DEFAULTS = {"task": "cartpole-swingup", "method": "cody", "seed": 1}
_FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig)}


def _help(name: str, note: str = "") -> str:
    """TrainConfig's help text of a field, its default, and what --resume does with it."""
    f = _FIELDS[name]
    default = "the preset's" if name == "steps" else f.default
    extra = f"; {note}" if note else ""
    resume = "changes the run's" if name in RESUMABLE_FIELDS else "must be the run's"
    return f"{f.metadata['help']} (default: {default}{extra}; with --resume: {resume})"


@with_config_options(TrainConfig, skip=_EXPLICIT)
@handle_errors
def train_command(
    task: Optional[str] = typer.Option(None, help=_help("task")),
    method: Optional[str] = typer.Option(None, help=_help("method", "docs/training.md, Methods")),
    seed: Optional[int] = typer.Option(None, help=_help("seed")),
    steps: Optional[int] = typer.Option(None, help=_help("steps", "the preset's")),
    preset: str = typer.Option("paper", help=f"One of {', '.join(PRESETS)} (paper: the paper's budget; cpu: about an hour on 2 CPU cores; smoke: minutes); ignored with --resume."),
    run_dir: Optional[Path] = typer.Option(None, help="Run folder (default: checkpoints/<task>-<method>-seed<N>)."),
    device: Optional[str] = typer.Option(None, help=_help("device")),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run from its snapshot, with the config it was started with (options given must agree, except --steps and --device)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing run folder."),
    **overrides: Any,
) -> None:
    """Train an agent from pixels and write its run folder (encoder.pt, policy.pt, logs)."""
    given = {k: v for k, v in dict(task=task, method=method, seed=seed, steps=steps, device=device,
                                   **overrides).items() if v is not None}
    if resume:
        folder = run_dir or runs.run_dir(get_task(task or _DEFAULTS["task"]).name,
                                         method or _DEFAULTS["method"], seed or _DEFAULTS["seed"])
        runs.prepare(folder, resume=True, force=force)  # a snapshot to resume from, not both flags
        result = train(resume_config(folder, given), folder, resume=True)
    else:
        result = train(make_config(preset, **{**_DEFAULTS, **given}), run_dir, force=force)
    ret = "n/a" if result.eval_return is None else f"{result.eval_return:.1f}"
    typer.echo(f"done: {result.env_step} env steps, last eval return {ret}")
    typer.echo(f"encoder checkpoint: {result.encoder_path}")
    typer.echo(f"policy checkpoint:  {result.policy_path}")
    typer.echo(f"logs: {result.run_dir / 'train.csv'}, {result.run_dir / 'eval.csv'}, "
               f"tensorboard --logdir {result.run_dir / 'tb'}")
    if not resume and preset in PRESET_NOTES:
        typer.echo(PRESET_NOTES[preset])


def register(app: typer.Typer) -> None:
    """Add `train` to the app."""
    app.command("train")(train_command)
