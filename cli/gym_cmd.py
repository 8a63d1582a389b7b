"""`cody gym`: the tasks as Gymnasium envs: list their ids, or check and step one (optionally encoded)."""

from __future__ import annotations

import typer

from cody_tools.gym_check import GymConfig, gym_check

from .common import add_command, config_command


@config_command(GymConfig)
def gym_command(cfg: GymConfig) -> None:
    """List the Gymnasium ids of the tasks, or make one env, optionally encoded by --encoder, and step it.

    In Python: import cody_tools.gym; gymnasium.make("cody/cartpole-swingup-v0"); docs/gym.md.
    """
    for line in gym_check(cfg).lines():
        typer.echo(line)


def register(app: typer.Typer) -> None:
    """Add `gym` to the app."""
    add_command(app, "gym", gym_command)
