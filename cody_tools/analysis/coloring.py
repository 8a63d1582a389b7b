"""Per-step values the tools colour points by: reward, step, episode, |action|, |qvel|, and each
state variable of the task's MuJoCo model (``qpos[i]`` / ``qvel[i]``, or its name)."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from ..errors import UsageError
from ..tasks import TASKS, get_task

if TYPE_CHECKING:  # the names and checks below are read by the command line, which imports no numpy
    import numpy as np

    from .rollouts import Rollouts

COLORINGS = ("reward", "step", "episode", "action", "qvel")
LABELS = {"reward": "reward", "step": "step in episode", "episode": "episode",
          "action": "|action|", "qvel": "|qvel| (joint speed)"}

# each domain's joints in qpos order, as its MuJoCo model has them (every one is a 1-dof slide or
# hinge, so joint i is qpos[i] and qvel[i]), with readable names; tests/test_coloring.py checks
# this against the models. A domain missing here is read from its model (``domain_joints``).
DOMAIN_JOINTS: dict[str, tuple[tuple[str, str], ...]] = {
    "cartpole": (("cart", "slide"), ("pole", "hinge")),            # model joints: slider, hinge_1
    "walker": (("rootz", "slide"), ("rootx", "slide"), ("rooty", "hinge"), ("right_hip", "hinge"),
               ("right_knee", "hinge"), ("right_ankle", "hinge"), ("left_hip", "hinge"),
               ("left_knee", "hinge"), ("left_ankle", "hinge")),
    "cheetah": (("rootx", "slide"), ("rootz", "slide"), ("rooty", "hinge"), ("bthigh", "hinge"),
                ("bshin", "hinge"), ("bfoot", "hinge"), ("fthigh", "hinge"), ("fshin", "hinge"),
                ("ffoot", "hinge")),
    "finger": (("proximal", "hinge"), ("distal", "hinge"), ("hinge", "hinge")),
    "reacher": (("shoulder", "hinge"), ("wrist", "hinge")),
    "ball_in_cup": (("cup_x", "slide"), ("cup_z", "slide"), ("ball_x", "slide"), ("ball_z", "slide")),
}
# readable names where the model's joint names are not (cartpole's slider and hinge_1)
MODEL_JOINT_NAMES = {"cartpole": {"cart": "slider", "pole": "hinge_1"}}
_INDEXED = re.compile(r"^(qpos|qvel)\[(\d+)\]$")


def domain_joints(domain: str) -> tuple[tuple[str, str], ...]:
    """(joint, ``slide`` or ``hinge``) of a domain in qpos order: the table's readable names, or,
    for a domain it lacks, the joints of its compiled MuJoCo model (``envs.model_joints``).

    Raises:
        UsageError: a domain whose model has a free or ball joint (no per-joint feature).
    """
    if domain in DOMAIN_JOINTS:
        return DOMAIN_JOINTS[domain]
    from ..envs import model_joints  # compiles the model (dm_control)

    return model_joints(domain)


def state_colorings(domain: str) -> dict[str, tuple[str, int]]:
    """Name -> (``qpos`` or ``qvel``, index) of a domain's state variables.

    A slide joint gives ``<joint> position`` and ``<joint> velocity``, a hinge ``<joint> angle``
    and ``<joint> angular velocity``; e.g. cartpole's ``cart position`` and ``pole angle``.
    """
    out: dict[str, tuple[str, int]] = {}
    for i, (joint, kind) in enumerate(domain_joints(domain)):
        pos, vel = ("position", "velocity") if kind == "slide" else ("angle", "angular velocity")
        out[f"{joint} {pos}"] = ("qpos", i)
        out[f"{joint} {vel}"] = ("qvel", i)
    return out


def colorings_for(task: str | None) -> list[str]:
    """Every colouring of a task: the general ones, then its state variables by name (only the
    general ones for None or a name outside the task registry)."""
    spec = TASKS.get(task or "")
    return [*COLORINGS, *(state_colorings(spec.domain) if spec else ())]


def state_help() -> str:
    """The state colourings of every domain, for --help."""
    parts = [f"{domain}: {', '.join(state_colorings(domain))}" for domain in DOMAIN_JOINTS]
    return "qpos[i], qvel[i], or a state variable by name (" + "; ".join(parts) + ")"


def _state_variable(coloring: str, domain: str) -> tuple[str, int] | None:
    named = state_colorings(domain).get(coloring)
    if named:
        return named
    m = _INDEXED.match(coloring)
    if m and int(m.group(2)) < len(domain_joints(domain)):
        return m.group(1), int(m.group(2))
    return None


def check_coloring(coloring: str, task: str | None = None) -> None:
    """Refuse a colouring that ``task`` does not have (without a task, or one outside the
    registry: that no task has).

    Raises:
        UsageError: naming the valid colourings of the task.
    """
    if coloring in COLORINGS:
        return
    if task not in TASKS:
        if any(_state_variable(coloring, d) for d in DOMAIN_JOINTS):
            return
        raise UsageError(f"unknown colouring '{coloring}' (--color-by); choose one of: {', '.join(COLORINGS)}, "
                         f"or {state_help()}")
    domain = get_task(task).domain
    if _state_variable(coloring, domain) is None:
        n = len(domain_joints(domain))
        indexed = f", qpos[0..{n - 1}], qvel[0..{n - 1}]" if n else ""
        raise UsageError(f"{task} has no colouring '{coloring}'; choose one of: "
                         f"{', '.join(colorings_for(task))}{indexed}")


def canonical_coloring(coloring: str, task: str) -> str:
    """A state variable by name (``qpos[1]`` -> ``pole angle`` on cartpole); others unchanged."""
    if coloring in COLORINGS:
        return coloring
    check_coloring(coloring, task)
    domain = get_task(task).domain
    var = _state_variable(coloring, domain)
    return next(k for k, v in state_colorings(domain).items() if v == var)


def color_label(coloring: str, task: str | None = None) -> str:
    """What a colouring shows, for legends and titles (``qpos[1]`` -> ``pole angle (qpos[1])``)."""
    if coloring in LABELS:
        return LABELS[coloring]
    if task is not None:
        var = _state_variable(coloring, get_task(task).domain)
        if var is not None:
            return f"{canonical_coloring(coloring, task)} ({var[0]}[{var[1]}])"
    return coloring


def color_values(rollouts: Rollouts, coloring: str, task: str | None = None) -> np.ndarray:
    """One float per step for a colouring (state variables need the rollouts' ``task``).

    Raises:
        UsageError: a colouring the task does not have.
    """
    import numpy as np

    if coloring == "reward":
        return rollouts.rewards.astype(np.float64)
    if coloring == "step":
        return rollouts.steps.astype(np.float64)
    if coloring == "episode":
        return rollouts.episodes.astype(np.float64)
    if coloring == "action":
        return np.linalg.norm(rollouts.actions.astype(np.float64), axis=1)
    if coloring == "qvel":
        return np.linalg.norm(rollouts.qvel.astype(np.float64), axis=1)
    if task is None:
        raise UsageError(f"colouring '{coloring}' needs the task; choose one of: {', '.join(COLORINGS)}")
    check_coloring(coloring, task)
    kind, index = _state_variable(coloring, get_task(task).domain)
    return getattr(rollouts, kind)[:, index].astype(np.float64)
