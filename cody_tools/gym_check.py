"""`cody gym`: list the Gymnasium ids of the tasks, or make one env (optionally encoded), check it and step it.

Gymnasium is imported when a check runs, never when this module is imported.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

from .errors import UsageError
from .options import SEED, check_fields, option

ENV_OPTIONS = ("frame_stack", "image_size", "action_repeat", "camera_id", "episode_length")


@dataclass
class GymConfig:
    """Options of ``gym_check`` (and `cody gym`)."""

    env_id: str | None = option(None, "A Gymnasium id (cody/cartpole-swingup-v0) or a task name; omit it to list "
                                "the registered ids.", argument=True)
    encoder: str | None = option(None, "Encode observations with this encoder: encoder.pt or its run folder, or an "
                                 "external encoder's .json/.pt.", path="in")
    frame_stack: int | None = option(None, "Frames per observation (default: the registry's, 3).", low=1, high=16)
    image_size: int | None = option(None, "Height and width of observation frames (default: 84).", low=16, high=512)
    action_repeat: int | None = option(None, "Simulator steps per agent step (default: the task's).", low=1, high=100)
    camera_id: int | None = option(None, "MuJoCo camera of the observations (default: 0).", low=0, high=64)
    episode_length: int | None = option(None, "Episode length in simulator steps (default: 1000).", low=1)
    steps: int = option(20, "Agent steps of uniform random actions to run.", low=0, high=1_000_000)
    seed: int = option(0, "Seed of reset() and of the random actions.", **SEED)
    check: bool = option(False, "Run Gymnasium's check_env on the pixel env first.")
    allow_cross_domain: bool = option(False, "Accept an encoder trained on another domain's scene.")

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        check_fields(self)  # each option's declared rule (options.py)
        if self.steps < 0:
            raise UsageError(f"steps must be >= 0, got {self.steps}")
        if not 0 <= self.seed < 2**32:
            raise UsageError(f"seed must be in [0, 2**32), got {self.seed}")
        if self.env_id is not None:
            from .gym import task_of  # imports (and registers with) Gymnasium

            task_of(self.env_id)
        elif self.encoder is not None:
            raise UsageError("--encoder needs an env id, e.g. cody gym cody/cartpole-swingup-v0 --encoder PATH")

    def env_kwargs(self) -> dict[str, int]:
        """The env options given (the others keep the registry's defaults)."""
        return {k: getattr(self, k) for k in ENV_OPTIONS if getattr(self, k) is not None}


@dataclass
class GymReport:
    """What `cody gym` prints: rows of (key, value)."""

    rows: list[tuple[str, str]] = field(default_factory=list)

    def lines(self) -> list[str]:
        """The rows as aligned text lines."""
        width = max((len(k) for k, _ in self.rows), default=0)
        return [f"{k:<{width}}  {v}" for k, v in self.rows]


def registered_table() -> GymReport:
    """One row per registered id: its action repeat and observation space at the defaults."""
    from .envs import TASKS
    from .gym import env_id

    return GymReport([(env_id(name), f"action repeat {spec.action_repeat}, observations Box(0, 255, (9, 84, 84), uint8)")
                      for name, spec in TASKS.items()])


def gym_check(cfg: GymConfig) -> GymReport:
    """List the ids, or make ``cfg.env_id`` (encoded with ``cfg.encoder``), optionally run
    Gymnasium's ``check_env`` on it, and step it with random actions.

    Raises:
        UnknownTaskError: An unknown id (the message lists the registered ones).
        UsageError: A bad env option, or an encoder that does not fit the env.
        CheckpointError: An encoder that does not load.
    """
    if cfg.env_id is None:
        return registered_table()
    from .gym import env_id, make, task_of

    gid = env_id(task_of(cfg.env_id).name)
    report = GymReport([("id", gid)])
    if cfg.check:
        report.rows.append(("check_env", _check(gid, cfg.env_kwargs())))
    env = make(gid, encoder=cfg.encoder, allow_cross_domain=cfg.allow_cross_domain, **cfg.env_kwargs())
    try:
        pixels = env.unwrapped.observation_space
        report.rows += [("pixels", str(pixels)), ("observations", str(env.observation_space)),
                        ("actions", str(env.action_space))]
        if cfg.encoder is not None:
            report.rows.append(("encoder", f"{cfg.encoder} ({env.encoder.meta['task']}, "
                                           f"{env.encoder.meta['method']}, on {env.encoder.device})"))
        report.rows += _random_steps(env, cfg.steps, cfg.seed)
    finally:
        env.close()
    return report


def _check(gid: str, kwargs: dict[str, int]) -> str:
    """Gymnasium's check_env on the pixel env, with its render mode: 'passed' and the warnings it gave."""
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(gid, render_mode="rgb_array", **kwargs)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
    finally:
        env.close()
    if not caught:
        return "passed"
    return f"passed with {len(caught)} warning(s): " + "; ".join(str(w.message).splitlines()[0] for w in caught)


def _random_steps(env, steps: int, seed: int) -> list[tuple[str, str]]:
    """Run ``steps`` random actions from ``reset(seed)``; rows of returns and speed."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    returns, ret, start = [], 0.0, time.perf_counter()
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        ret += float(reward)
        if terminated or truncated:
            returns.append(ret)
            ret = 0.0
            obs, _ = env.reset()
    seconds = time.perf_counter() - start
    rows = [("random steps", f"{steps} (seed {seed}): return {ret:.2f} so far"
                             + (f", {len(returns)} finished episode(s)" if returns else "")),
            ("last observation", f"shape {tuple(obs.shape)}, dtype {obs.dtype}")]
    if steps:
        rows.append(("speed", f"{steps / seconds:.1f} agent steps/s ({1000 * seconds / steps:.1f} ms each)"))
    return rows
