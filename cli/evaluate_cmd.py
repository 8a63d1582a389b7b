"""`cody evaluate`: the return of a checkpoint's policy, or of random or zero actions, on a task."""

from __future__ import annotations

import json

import typer

from cody_tools.evaluate import EvaluateConfig, policy_returns

from .common import config_command


@config_command(EvaluateConfig)
def evaluate_command(cfg: EvaluateConfig) -> None:
    """Mean return of a checkpoint's policy, or of random or zero actions, over episodes."""
    result = policy_returns(cfg)
    typer.echo(json.dumps(result.to_dict(), indent=2) if cfg.json else result.line())


def register(app: typer.Typer) -> None:
    """Add `evaluate` to the app."""
    app.command("evaluate")(evaluate_command)
