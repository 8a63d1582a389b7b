"""The task registry: each benchmark task's name, dm_control domain and task, action repeat and
batch size, and the look-up by name or alias.

Plain data, no simulator: the command line reads it for its choices and help without importing
dm_control or torch. ``envs.make_env`` builds the environment of a :class:`TaskSpec`.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from .errors import UnknownTaskError

__all__ = ["ALIASES", "TASKS", "TaskSpec", "get_task", "task_names"]


@dataclass(frozen=True)
class TaskSpec:
    """A registered DMC task.

    Attributes:
        name: Registry key, ``"<domain>-<task>"``.
        domain: dm_control domain name, e.g. ``"ball_in_cup"``.
        task: dm_control task name, e.g. ``"catch"``.
        action_repeat: Default number of env steps per agent step.
        batch_size: Default training batch size.
    """

    name: str
    domain: str
    task: str
    action_repeat: int
    batch_size: int


def _spec(domain: str, task: str, action_repeat: int, batch_size: int = 256) -> TaskSpec:
    return TaskSpec(f"{domain}-{task}", domain, task, action_repeat, batch_size)


TASKS: dict[str, TaskSpec] = {
    s.name: s
    for s in (
        _spec("ball_in_cup", "catch", 4),
        _spec("finger", "spin", 2),
        _spec("reacher", "easy", 4),
        _spec("cartpole", "swingup", 8),
        _spec("cartpole", "balance", 8),
        _spec("walker", "walk", 2),
        _spec("walker", "run", 2),
        _spec("walker", "stand", 2),
        _spec("cheetah", "run", 4, 512),
    )
}

ALIASES: dict[str, str] = {"ball-in-cup-catch": "ball_in_cup-catch"}


def task_names() -> list[str]:
    """Every name ``get_task`` accepts: the registry's in alphabetical order, then the aliases."""
    return [*sorted(TASKS), *ALIASES]


def get_task(name: str) -> TaskSpec:
    """Look up a task by registry name or alias.

    Args:
        name: A key of :data:`TASKS` or :data:`ALIASES`.

    Returns:
        The matching :class:`TaskSpec`.

    Raises:
        UnknownTaskError: If the name is unknown; the one-line message suggests
            the closest name and lists all known tasks.
    """
    if name in TASKS:
        return TASKS[name]
    if name in ALIASES:
        return TASKS[ALIASES[name]]
    raise UnknownTaskError(_unknown_task_message(name))


def _unknown_task_message(name: str) -> str:
    close = difflib.get_close_matches(name, task_names(), n=1)
    hint = f"; did you mean '{ALIASES.get(close[0], close[0])}'?" if close else ";"
    return f"unknown task '{name}'{hint} known tasks: {', '.join(sorted(TASKS))}"
