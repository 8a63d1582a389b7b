"""DeepMind Control Suite environments with pixel observations and frame stacking.

The registry :data:`TASKS` (``tasks.py``, re-exported here) lists the benchmark tasks with
their customary action repeat and batch size. :func:`make_env` builds a :class:`DMCEnv` whose
:meth:`DMCEnv.reset` and :meth:`DMCEnv.step` return :class:`Step` records.

Rendering goes through MuJoCo; choose the backend with the ``MUJOCO_GL``
environment variable (e.g. ``egl``) *before* importing dm_control. This module
never sets it.
"""

from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import UnknownTaskError, UsageError
from .tasks import ALIASES, TASKS, TaskSpec, get_task, task_names

__all__ = [
    "ALIASES",
    "TASKS",
    "DMCEnv",
    "Step",
    "TaskSpec",
    "UnknownTaskError",
    "get_task",
    "make_env",
    "task_names",
]


# the MuJoCo camera cody's observations come from (make_env's default)
CODY_CAMERA = 0
OBS_INPUTS = ("uint8", "float01")      # uint8 in 0..255, or float32 in 0..1
CHANNEL_ORDERS = ("rgb", "bgr")


@dataclass(frozen=True)
class ObservationSpec:
    """What an encoder takes: stacked RGB frames of one camera, in one input convention.

    Attributes:
        frame_stack: frames per observation, stacked along channels (3 per frame).
        image_size: side of the square frames in pixels (0: not pixels, a state vector).
        input: ``uint8`` (0..255) or ``float01`` (float32, 0..1).
        channel_order: ``rgb`` or ``bgr`` within each frame.
        camera: the MuJoCo camera id of the frames.
    """

    frame_stack: int
    image_size: int
    input: str = "uint8"
    channel_order: str = "rgb"
    camera: int = CODY_CAMERA

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        """(3 * frame_stack, image_size, image_size): one observation."""
        return 3 * self.frame_stack, self.image_size, self.image_size


@dataclass
class Step:
    """What the environment returns after a reset or an agent step.

    Attributes:
        obs: Pixels: uint8 ``(3*k, H, W)``, the last ``k`` frames stacked on the
            channel axis, oldest first. State: float32 ``(D,)``.
        frame: Pixels: the newest uint8 frame ``(3, H, W)``; state mode: None.
        item: What a replay buffer stores once per step: the newest frame for
            pixels, the state vector for state mode.
        reward: Reward summed over the action repeat (0.0 at reset).
        discount: Always 1.0: the DMC time limit is not a terminal state.
        last: True when the episode is over.
        qpos: float64 copy of ``physics.data.qpos``.
        qvel: float64 copy of ``physics.data.qvel``.
        step: Agent steps since reset.
    """

    obs: np.ndarray
    frame: np.ndarray | None
    item: np.ndarray
    reward: float
    discount: float
    last: bool
    qpos: np.ndarray
    qvel: np.ndarray
    step: int


def _check_min(name: str, value: int, minimum: int) -> None:
    if int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


class DMCEnv:
    """A dm_control task with action repeat, pixel rendering and frame stacking.

    Build it with :func:`make_env`.
    """

    def __init__(
        self,
        spec: TaskSpec,
        *,
        seed: int,
        pixels: bool = True,
        frame_stack: int = 3,
        image_size: int = 84,
        camera_id: int = 0,
        action_repeat: int | None = None,
        episode_length: int = 1000,
        render_size: int = 0,
    ) -> None:
        """Validate the settings and load the dm_control environment.

        Args: see :func:`make_env`.
        """
        action_repeat = spec.action_repeat if action_repeat is None else action_repeat
        _check_min("frame_stack", frame_stack, 1)
        _check_min("image_size", image_size, 16)
        _check_min("action_repeat", action_repeat, 1)
        _check_min("episode_length", episode_length, 1)
        _check_min("render_size", render_size, 0)

        from dm_control import suite  # deferred: importing it picks the GL backend

        self._spec = spec
        self._pixels = bool(pixels)
        self._k = int(frame_stack) if self._pixels else 1
        self._size = int(image_size)
        self._camera_id = int(camera_id)
        self._repeat = int(action_repeat)
        self._length = int(episode_length)
        self._env = suite.load(spec.domain, spec.task, task_kwargs={"random": seed})
        # the offscreen framebuffer is sized from the model when the first render creates it
        vis = self._env.physics.model.vis.global_
        vis.offwidth, vis.offheight = max(vis.offwidth, render_size), max(vis.offheight, render_size)

        aspec = self._env.action_spec()
        self._low = np.broadcast_to(aspec.minimum, aspec.shape).astype(np.float32)
        self._high = np.broadcast_to(aspec.maximum, aspec.shape).astype(np.float32)
        self._state_dim = sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values())

        self._frames: deque[np.ndarray] = deque(maxlen=self._k)
        self._env_steps = 0
        self._agent_steps = 0
        self._done = True
        self._needs_reset = True

    # ---- properties -------------------------------------------------------

    @property
    def spec(self) -> TaskSpec:
        """The task this environment runs."""
        return self._spec

    @property
    def pixels(self) -> bool:
        """Whether observations are rendered frames (else state vectors)."""
        return self._pixels

    @property
    def action_repeat(self) -> int:
        """Env steps per agent step."""
        return self._repeat

    @property
    def frame_stack(self) -> int:
        """Frames per observation (1 in state mode)."""
        return self._k

    @property
    def image_size(self) -> int:
        """Height and width of rendered frames."""
        return self._size

    @property
    def camera_id(self) -> int:
        """The MuJoCo camera that observations (and :meth:`render`) see through."""
        return self._camera_id

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """``(3*k, H, W)`` for pixels, ``(D,)`` for state."""
        if self._pixels:
            return (3 * self._k, self._size, self._size)
        return (self._state_dim,)

    @property
    def item_shape(self) -> tuple[int, ...]:
        """Shape of :attr:`Step.item`: one frame ``(3, H, W)`` or ``(D,)``."""
        if self._pixels:
            return (3, self._size, self._size)
        return (self._state_dim,)

    @property
    def item_dtype(self) -> type:
        """``np.uint8`` for pixels, ``np.float32`` for state."""
        return np.uint8 if self._pixels else np.float32

    @property
    def action_dim(self) -> int:
        """Number of action dimensions."""
        return int(self._low.shape[0])

    @property
    def action_low(self) -> np.ndarray:
        """Lower action bounds, float32 ``(action_dim,)``."""
        return self._low.copy()

    @property
    def action_high(self) -> np.ndarray:
        """Upper action bounds, float32 ``(action_dim,)``."""
        return self._high.copy()

    @property
    def episode_length(self) -> int:
        """Episode length in env steps (not agent steps)."""
        return self._length

    @property
    def control_timestep(self) -> float:
        """Simulated seconds of one env step (an agent step lasts ``action_repeat`` of them)."""
        return float(self._env.control_timestep())

    @property
    def physics(self) -> Any:
        """The underlying dm_control physics (read access for diagnostics)."""
        return self._env.physics

    # ---- episode ----------------------------------------------------------

    def reset(self) -> Step:
        """Start a new episode.

        Returns:
            The first step; in pixel mode its stack holds ``k`` copies of the
            first frame.
        """
        time_step = self._env.reset()
        self._env_steps = 0
        self._agent_steps = 0
        self._needs_reset = False
        frame = self._observe(time_step.observation, reset=True)
        return self._make_step(time_step.observation, frame, 0.0, last=False)

    def step(self, action: np.ndarray) -> Step:
        """Apply an action for ``action_repeat`` env steps.

        The action is clipped to the bounds. Repeats stop early when the
        episode ends. Pixel mode renders once, after the repeats.

        Args:
            action: Array-like of shape ``(action_dim,)``.

        Returns:
            The resulting step with the reward summed over the repeats.

        Raises:
            RuntimeError: If called before :meth:`reset` or after the episode ended.
            ValueError: If the action has the wrong shape.
        """
        if self._needs_reset:
            raise RuntimeError("episode is over (or never started): call reset() first")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self._low.shape:
            raise ValueError(f"action must have shape {self._low.shape}, got {action.shape}")
        action = np.clip(action, self._low, self._high)

        reward, dm_last = 0.0, False
        for _ in range(self._repeat):
            time_step = self._env.step(action)
            self._env_steps += 1
            reward += float(time_step.reward or 0.0)
            dm_last = time_step.last()
            if dm_last or self._env_steps >= self._length:
                break
        self._agent_steps += 1
        last = dm_last or self._env_steps >= self._length
        self._needs_reset = last
        frame = self._observe(time_step.observation, reset=False)
        return self._make_step(time_step.observation, frame, reward, last=last)

    def replay_actions(self, random_state: dict[str, Any], actions: Any) -> Step:
        """Re-create an episode in progress: reset from ``random_state`` (the task's state before
        that episode's reset, :meth:`random_state`) and apply ``actions`` in order. MuJoCo steps
        deterministically, so physics, frame stack and step counters equal the original episode's.

        Returns:
            The step after the last action (the reset's step when ``actions`` is empty).
        """
        self.set_random_state(random_state)
        step = self.reset()
        for action in actions:
            step = self.step(np.asarray(action))
        return step

    def render(self, size: int) -> np.ndarray:
        """The current physics state seen through the observation camera, rendered at ``size``.

        A picture for people (videos), not an observation: it leaves the frame stack alone
        and works in state mode too.

        Args:
            size: Height and width in pixels; above 480 the environment must have been made
                with ``render_size >= size`` (MuJoCo's default framebuffer is 640x480).

        Returns:
            uint8 ``(size, size, 3)``, channels last.

        Raises:
            ValueError: If ``size`` does not fit the offscreen framebuffer.
        """
        vis = self._env.physics.model.vis.global_
        if size > min(vis.offwidth, vis.offheight):
            raise ValueError(f"render size {size} exceeds the offscreen framebuffer "
                             f"{vis.offwidth}x{vis.offheight}; make the env with render_size >= {size}")
        return self._env.physics.render(size, size, camera_id=self._camera_id)

    def _observe(self, observation: dict[str, np.ndarray], *, reset: bool) -> np.ndarray | None:
        """Render and push a frame (pixels) and return it; None in state mode."""
        if not self._pixels:
            return None
        image = self._env.physics.render(self._size, self._size, camera_id=self._camera_id)
        frame = np.ascontiguousarray(image.transpose(2, 0, 1))
        if reset:
            self._frames.clear()
            self._frames.extend([frame] * self._k)
        else:
            self._frames.append(frame)
        return frame

    def _make_step(
        self,
        observation: dict[str, np.ndarray],
        frame: np.ndarray | None,
        reward: float,
        *,
        last: bool,
    ) -> Step:
        if frame is not None:
            obs = np.concatenate(self._frames, axis=0)
            item = frame
        else:
            obs = _flatten_observation(observation)
            item = obs.copy()
        data = self._env.physics.data
        return Step(
            obs=obs,
            frame=frame,
            item=item,
            reward=float(reward),
            discount=1.0,
            last=bool(last),
            qpos=np.array(data.qpos, dtype=np.float64),
            qvel=np.array(data.qvel, dtype=np.float64),
            step=self._agent_steps,
        )

    # ---- RNG state --------------------------------------------------------

    def reseed(self, seed: int) -> None:
        """Reseed the task's ``np.random.RandomState`` (drives resets), as a new environment
        made with this seed would have it: the next :meth:`reset` draws from it.

        Args:
            seed: An integer in ``[0, 2**32)``.
        """
        self._env.task.random.seed(int(seed))

    def random_state(self) -> dict[str, Any]:
        """Snapshot the task's ``np.random.RandomState`` (drives resets).

        Returns:
            ``{"keys": int64 tensor (624,), "pos": int, "has_gauss": int,
            "cached_gaussian": float}``, storable with ``torch.save`` and
            loadable with ``torch.load(..., weights_only=True)``.
        """
        import torch

        _, keys, pos, has_gauss, cached = self._env.task.random.get_state()
        return {
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        }

    def set_random_state(self, state: dict[str, Any]) -> None:
        """Restore a snapshot taken by :meth:`random_state`.

        Args:
            state: The dict returned by :meth:`random_state` (keys may be a
                tensor or a numpy array).
        """
        import torch

        keys = state["keys"]
        keys = keys.numpy() if isinstance(keys, torch.Tensor) else np.asarray(keys)
        self._env.task.random.set_state(
            (
                "MT19937",
                keys.astype(np.uint32),
                int(state["pos"]),
                int(state["has_gauss"]),
                float(state["cached_gaussian"]),
            )
        )

    def close(self) -> None:
        """Release the dm_control environment and its rendering context."""
        self._env.close()

    def __enter__(self) -> DMCEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _flatten_observation(observation: dict[str, np.ndarray]) -> np.ndarray:
    """Concatenate dm_control's observation dict values, in order, as float32."""
    parts = [np.asarray(v, dtype=np.float32).ravel() for v in observation.values()]
    return np.concatenate(parts)


def make_env(
    task: str | TaskSpec,
    *,
    seed: int,
    pixels: bool = True,
    frame_stack: int = 3,
    image_size: int = 84,
    camera_id: int = 0,
    action_repeat: int | None = None,
    episode_length: int = 1000,
    render_size: int = 0,
) -> DMCEnv:
    """Create a DMC environment.

    Args:
        task: Registry name, alias or :class:`TaskSpec`.
        seed: Seed of the task's random state (``task_kwargs={"random": seed}``).
        pixels: Render frames (True) or return flat state vectors (False).
        frame_stack: Frames per pixel observation (ignored in state mode).
        image_size: Height and width of rendered frames, >= 16.
        camera_id: MuJoCo camera used for rendering.
        action_repeat: Env steps per agent step; None uses the task default.
        episode_length: Episode length in env steps.
        render_size: The largest :meth:`DMCEnv.render` size to make room for (0: MuJoCo's
            default framebuffer, 640x480, is enough).

    Returns:
        The environment; call :meth:`DMCEnv.reset` before stepping.

    Raises:
        UnknownTaskError: For an unknown task name.
        ValueError: For an out-of-range setting.
    """
    spec = task if isinstance(task, TaskSpec) else get_task(task)
    return DMCEnv(
        spec,
        seed=seed,
        pixels=pixels,
        frame_stack=frame_stack,
        image_size=image_size,
        camera_id=camera_id,
        action_repeat=action_repeat,
        episode_length=episode_length,
        render_size=render_size,
    )


def env_for_checkpoint(meta: dict[str, Any], *, seed: int, pixels: bool = True, render_size: int = 0) -> DMCEnv:
    """An environment with the task settings a checkpoint's metadata records: its task, and its
    run's frame stack, image size, action repeat and episode length (``meta["config"]``).

    Args:
        meta: the metadata of an encoder.pt or policy.pt, or of any encoder source.
        seed: the task's seed (episodes may reseed it).
        pixels: render frames (False: state vectors, as a state-sac policy acts on).
        render_size: see ``make_env``.
    """
    c = meta["config"]
    return make_env(meta["task"], seed=seed, pixels=pixels, frame_stack=c["frame_stack"], image_size=c["image_size"],
                    action_repeat=c["action_repeat"], episode_length=c["episode_length"], render_size=render_size)


# MuJoCo joint types (mjtJoint) that move one qpos and one qvel entry
_ONE_DOF_JOINTS = {2: "slide", 3: "hinge"}
_MULTI_DOF_JOINTS = {0: "free", 1: "ball"}


@functools.lru_cache(maxsize=None)
def model_joints(domain: str) -> tuple[tuple[str, str], ...]:
    """(joint name, ``slide`` or ``hinge``) of a domain's compiled MuJoCo model, in qpos order.

    Read from the model itself (``jnt_type``), for any domain of the task registry.

    Raises:
        UsageError: a domain outside the registry, or a model with a free or ball joint (several
            qpos entries per joint, quaternions: no per-joint position or angle to name).
    """
    from dm_control import suite

    task = next((t for t in TASKS.values() if t.domain == domain), None)
    if task is None:
        raise UsageError(f"domain '{domain}' has no task in the registry; known domains: "
                         f"{', '.join(sorted({t.domain for t in TASKS.values()}))}")
    return joints_of(suite.load(task.domain, task.task, task_kwargs={"random": 0}).physics.model, domain)


def joints_of(model: Any, domain: str) -> tuple[tuple[str, str], ...]:
    """(joint name, ``slide`` or ``hinge``) of a compiled MuJoCo model (see ``model_joints``)."""
    out = []
    for j in range(model.njnt):
        kind = int(model.jnt_type[j])
        if kind not in _ONE_DOF_JOINTS:
            raise UsageError(f"domain '{domain}': joint '{model.id2name(j, 'joint')}' is a "
                             f"{_MULTI_DOF_JOINTS.get(kind, kind)} joint; its state features (slide positions, "
                             "hinge angles) are defined for 1-dof joints only")
        out.append((model.id2name(j, "joint"), _ONE_DOF_JOINTS[kind]))
    return tuple(out)
