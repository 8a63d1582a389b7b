"""``CodyEnv``: a task of the registry as a Gymnasium environment, pixels in, actions out.

It runs the toolkit's own :class:`~cody_tools.envs.DMCEnv` underneath, so for the same seed and
actions it gives the same observations and rewards as ``make_env(task, seed=seed)``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from ..envs import DMCEnv, Step, TaskSpec, get_task, make_env
from ..errors import UsageError

RENDER_MODES = ("rgb_array",)
DMC_FRAMEBUFFER = 480  # MuJoCo's default offscreen buffer is 640x480: larger renders need more


class CodyEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """A DeepMind Control task from pixels, the way the toolkit trains on it.

    Observations are the last ``frame_stack`` RGB frames stacked on the channel axis, oldest
    first: ``Box(0, 255, (3 * frame_stack, image_size, image_size), uint8)``. The action space
    is the task's (``[-1, 1]`` per dimension for every registered task); actions are clipped to
    it. Each step applies the action for ``action_repeat`` simulator steps and returns the summed
    reward. The tasks have no terminal states: ``terminated`` is always False, and the time limit
    (``episode_length`` simulator steps, or the task's own) ends an episode with ``truncated``.

    Seeding follows Gymnasium: ``reset(seed=s)`` seeds the task's random state as
    ``make_env(task, seed=s)`` would, and later ``reset()`` calls continue that stream. A first
    ``reset()`` without a seed draws one from :attr:`np_random`.

    ``info`` holds ``qpos`` and ``qvel``, copies of the physics state after the step.

    Build it with ``gymnasium.make("cody/<task>-v0", ...)`` after ``import cody_tools.gym``.
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": None}

    def __init__(
        self,
        task: str,
        *,
        frame_stack: int = 3,
        image_size: int = 84,
        action_repeat: int | None = None,
        camera_id: int = 0,
        episode_length: int = 1000,
        render_mode: str | None = None,
        render_size: int = 256,
    ) -> None:
        """Load the task.

        Args:
            task: A task name of the registry (``cody_tools.envs.TASKS``) or an alias.
            frame_stack: Frames per observation.
            image_size: Height and width of the observation frames, >= 16.
            action_repeat: Simulator steps per agent step; None: the registry's value for the task.
            camera_id: MuJoCo camera of observations and of :meth:`render`.
            episode_length: Episode length in simulator steps (not agent steps).
            render_mode: ``"rgb_array"`` (``render()`` returns a frame) or None.
            render_size: Height and width of the frames ``render()`` returns.

        Raises:
            UnknownTaskError: For an unknown task (the message lists the known ones).
            UsageError: For a setting out of range or an unknown render mode.
        """
        spec = get_task(task)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise UsageError(f"unknown render_mode {render_mode!r}; choose one of: {', '.join(RENDER_MODES)}, None")
        if int(render_size) != render_size or render_size < 1:
            raise UsageError(f"render_size must be a positive integer, got {render_size!r}")
        try:
            self._dmc: DMCEnv = make_env(
                spec, seed=0, frame_stack=frame_stack, image_size=image_size, camera_id=camera_id,
                action_repeat=action_repeat, episode_length=episode_length,
                # only a frame larger than MuJoCo's default buffer needs a larger one
                render_size=render_size if render_size > DMC_FRAMEBUFFER else 0)
        except UsageError:
            raise
        except ValueError as exc:  # make_env's range checks: one line, as a usage error
            raise UsageError(str(exc)) from None
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.observation_space = spaces.Box(0, 255, self._dmc.obs_shape, np.uint8)
        self.action_space = spaces.Box(self._dmc.action_low, self._dmc.action_high, dtype=np.float32)
        seconds = self._dmc.control_timestep * self._dmc.action_repeat
        self.metadata = {**self.metadata, "render_fps": 1.0 / seconds}
        self._seeded = False
        self._closed = False

    # ---- what the env is (the encoded-observation wrapper checks these) ----

    @property
    def task(self) -> TaskSpec:
        """The registry entry of the task this env runs."""
        return self._dmc.spec

    @property
    def frame_stack(self) -> int:
        """Frames per observation."""
        return self._dmc.frame_stack

    @property
    def image_size(self) -> int:
        """Height and width of the observation frames."""
        return self._dmc.image_size

    @property
    def camera_id(self) -> int:
        """The MuJoCo camera observations are rendered from."""
        return self._dmc.camera_id

    @property
    def action_repeat(self) -> int:
        """Simulator steps per agent step."""
        return self._dmc.action_repeat

    @property
    def physics(self) -> Any:
        """The dm_control physics (read access: diagnostics, probes)."""
        return self._dmc.physics

    # ---- the Gymnasium API ---------------------------------------------------

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode.

        Args:
            seed: Seeds the task's random state (initial states); an integer in ``[0, 2**32)``.
            options: Accepted for the API; no option is read.

        Returns:
            ``(observation, info)``; the first observation stacks copies of the first frame.

        Raises:
            UsageError: For a seed outside ``[0, 2**32)``.
        """
        if seed is not None and not 0 <= seed < 2**32:
            raise UsageError(f"seed must be an integer in [0, 2**32), got {seed!r}")
        super().reset(seed=seed)
        if seed is not None:
            self._dmc.reseed(seed)
        elif not self._seeded:
            self._dmc.reseed(int(self.np_random.integers(2**32)))
        self._seeded = True
        step = self._dmc.reset()
        return step.obs, _info(step)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for ``action_repeat`` simulator steps.

        Returns:
            ``(observation, reward, terminated, truncated, info)``: the reward summed over the
            repeats; ``terminated`` False (no terminal states); ``truncated`` True at the time limit.

        Raises:
            RuntimeError: If the episode is over (or never started): call ``reset()``.
            ValueError: If the action has the wrong shape.
        """
        step = self._dmc.step(action)
        return step.obs, step.reward, False, step.last, _info(step)

    def render(self) -> np.ndarray | None:
        """The current state seen through the observation camera.

        Returns:
            uint8 ``(render_size, render_size, 3)`` with ``render_mode="rgb_array"``; None (and a
            Gymnasium warning) without a render mode.
        """
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        return self._dmc.render(self.render_size)

    def close(self) -> None:
        """Release the simulator and its rendering context (a second call does nothing)."""
        if not self._closed:
            self._dmc.close()
            self._closed = True


def _info(step: Step) -> dict[str, Any]:
    """Fresh arrays each call: users keep what an env returns."""
    return {"qpos": step.qpos, "qvel": step.qvel}
