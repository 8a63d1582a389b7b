"""The Gymnasium ids of the registry's tasks: ``cody/<task>-v0``, registered on import of ``cody_tools.gym``."""

from __future__ import annotations

import difflib
from typing import Any

import gymnasium

from ..envs import TASKS, TaskSpec, get_task
from ..errors import UnknownTaskError

NAMESPACE = "cody"
VERSION = 0
ENTRY_POINT = "cody_tools.gym.env:CodyEnv"


def env_id(task: str) -> str:
    """The Gymnasium id of a task: ``cartpole-swingup`` -> ``cody/cartpole-swingup-v0``.

    Raises:
        UnknownTaskError: For a name that is no task or alias.
    """
    return f"{NAMESPACE}/{get_task(task).name}-v{VERSION}"


def registered_ids() -> tuple[str, ...]:
    """The id of every task of the registry, in registry order."""
    return tuple(env_id(name) for name in TASKS)


def default_kwargs(spec: TaskSpec) -> dict[str, Any]:
    """The options an id is registered with: the registry's defaults for the task."""
    return {"task": spec.name, "frame_stack": 3, "image_size": 84, "action_repeat": spec.action_repeat,
            "camera_id": 0, "episode_length": 1000}


def register_tasks() -> None:
    """Register every task of the registry with Gymnasium (again a no-op).

    Episodes end by the env's own time limit (``truncated``), so no ``TimeLimit`` is added.
    """
    for name, spec in TASKS.items():
        gid = env_id(name)
        if gid not in gymnasium.registry:
            gymnasium.register(gid, entry_point=ENTRY_POINT, kwargs=default_kwargs(spec))


def task_of(name: str) -> TaskSpec:
    """The task of a Gymnasium id (``cody/cartpole-swingup-v0``) or of a task name.

    Raises:
        UnknownTaskError: For anything else; the one-line message lists the registered ids.
    """
    prefix, suffix = f"{NAMESPACE}/", f"-v{VERSION}"
    bare = name[len(prefix):-len(suffix)] if name.startswith(prefix) and name.endswith(suffix) else name
    if "/" not in bare:
        try:
            return get_task(bare)
        except UnknownTaskError:
            pass
    close = difflib.get_close_matches(name, registered_ids(), n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ";"
    raise UnknownTaskError(f"unknown environment id '{name}'{hint} registered: {', '.join(registered_ids())}")


def make(name: str, *, encoder: Any = None, allow_cross_domain: bool = False, **kwargs: Any) -> gymnasium.Env:
    """``gymnasium.make`` for a task, optionally with its observations encoded.

    Args:
        name: A Gymnasium id (``cody/cartpole-swingup-v0``) or a task name (``cartpole-swingup``).
        encoder: None for pixel observations; else a loaded encoder or the path of one (see
            :class:`~cody_tools.gym.EncodedObservation`).
        allow_cross_domain: Let an encoder of another domain's scene through.
        **kwargs: ``CodyEnv`` options (``frame_stack``, ``image_size``, ``action_repeat``,
            ``camera_id``, ``episode_length``, ``render_mode``, ``render_size``).

    Raises:
        UnknownTaskError: An unknown id or task (the message lists the registered ids).
        UsageError: A bad option, or an encoder that does not fit the env.
        CheckpointError: An encoder path that cannot be loaded.
    """
    from .encoded import EncodedObservation  # the wrapper imports torch-side loading

    register_tasks()
    env = gymnasium.make(env_id(task_of(name).name), **kwargs)
    if encoder is None:
        return env
    try:
        return EncodedObservation(env, encoder, allow_cross_domain=allow_cross_domain)
    except BaseException:
        env.close()
        raise

