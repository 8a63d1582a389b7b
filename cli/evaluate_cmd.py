"""`cody evaluate`: the return of a checkpoint's policy, or of random or zero actions, on a task."""

from __future__ import annotations

import json

import typer

from cody_tools.evaluate_config import EvaluateConfig

from .common import add_command, config_command


@config_command(EvaluateConfig)
def evaluate_command(cfg: EvaluateConfig) -> None:
    """Mean return of a checkpoint's policy, or of random or zero actions, over episodes."""
    from cody_tools.evaluate import policy_returns

    result = policy_returns(cfg)
    typer.echo(json.dumps(result.to_dict(), indent=2) if cfg.json else result.line())


def register(app: typer.Typer) -> None:
    """Add `evaluate` to the app."""
    add_command(app, "evaluate", evaluate_command)
