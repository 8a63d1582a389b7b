"""Rollouts of a checkpoint's task with its latents, cached in the run folder for every tool."""

from __future__ import annotations

import hashlib
import io
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import numpy as np

from ..checkpoints import LoadedEncoder, load_policy
from ..external import external_digest, is_external, load_any_encoder, require_renderable
from ..envs import make_env
from ..errors import UsageError
from ..fileio import atomic_write_bytes, file_digest
from ..progress import StepProgress
from ..runs import POLICY, encoder_file

POLICIES = ("trained", "random")
CACHE_VERSION = 1


@dataclass
class Rollouts:
    """Per-step records of rollouts, all arrays aligned on the first axis (T steps).

    Row t holds the observation before the action: its newest RGB frame, its latent and
    physics state, then the action taken and the reward that followed.
    """

    frames: np.ndarray    # (T, 3, H, W) uint8, newest frame of the stacked observation
    latents: np.ndarray   # (T, latent_dim) float32
    actions: np.ndarray   # (T, action_dim) float32
    rewards: np.ndarray   # (T,) float32
    episodes: np.ndarray  # (T,) int64 episode id
    steps: np.ndarray     # (T,) int64 agent step within the episode
    qpos: np.ndarray      # (T, nq) float64
    qvel: np.ndarray      # (T, nv) float64

    def __len__(self) -> int:
        return int(self.latents.shape[0])

    def to_npz_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez(buf, cache_version=CACHE_VERSION, **{f.name: getattr(self, f.name) for f in fields(self)})
        return buf.getvalue()

    @classmethod
    def from_npz(cls, path: Path) -> "Rollouts":
        with np.load(path, allow_pickle=False) as data:
            return cls(**{f.name: data[f.name] for f in fields(cls)})


def policy_file(path: str | os.PathLike) -> Path:
    """The ``policy.pt`` of a run folder, or ``path`` itself when it is a file."""
    path = Path(path)
    return path / POLICY if path.is_dir() else path


def check_policy(policy: str | None) -> None:
    """Refuse a ``--policy`` that is neither trained, random nor a policy.pt (or its run folder)."""
    if policy is None or policy in POLICIES:
        return
    if not policy_file(policy).is_file():
        raise UsageError(f"--policy {policy}: not 'trained', 'random', or an existing policy.pt or "
                         "run folder holding one")


def resolve_policy(encoder_path: Path, policy: str | None) -> Path | None:
    """The policy.pt whose deterministic actions drive the rollouts, or None for uniform random actions.

    ``policy``: None (the run folder's own policy.pt when it exists, else random), ``trained``
    (the run folder's own, which must exist), ``random``, or a policy.pt or run folder.
    """
    own = Path(encoder_path).parent / POLICY
    if policy is None:
        return own if own.is_file() else None
    if policy == "random":
        return None
    if policy == "trained":
        if not own.is_file():
            raise UsageError(f"--policy trained needs {own}, which does not exist; use --policy random")
        return own
    check_policy(policy)
    return policy_file(policy)


def rollout_policy(group: list[Path], policy: str | None) -> tuple[Path | None, str | None]:
    """The policy.pt of a task's rollouts (None: random actions) and a warning when a compared
    encoder drives the actions: its view of each frame then reaches every regressor through them.

    Used wherever checkpoints are compared on shared rollouts (`cody markov`, `cody browse`).

    Args:
        group: encoder.pt paths of one task; rollouts are collected with the first.
        policy: the ``--policy`` given (see ``resolve_policy``); None means random actions when
            several checkpoints are compared, the checkpoint's own policy when it is alone.

    Returns:
        The policy.pt (None: uniform random actions) and a one-line warning, or None.
    """
    if policy is None and len(group) > 1:
        return None, None
    chosen = resolve_policy(group[0], policy)
    drivers = [p for p in group if chosen is not None and chosen.resolve() == (p.parent / POLICY).resolve()]
    if len(group) > 1 and drivers:
        return chosen, (f"the rollouts come from {chosen}, which acts on the latents of the compared encoder "
                        f"{drivers[0]}: the actions carry its view to every regressor, so the comparison "
                        "favours it; drop --policy for random actions")
    return chosen, None


@dataclass
class SharedRollouts:
    """Rollouts that several checkpoints of one task are measured on, and how they were made."""

    rollouts: Rollouts
    source: Path              # the checkpoint whose latents ``rollouts.latents`` are
    policy: Path | None       # the policy.pt that acted (None: uniform random actions)
    warning: str | None       # set when that policy acts on a compared encoder


def collect_shared(paths: list[Path], policy: str | None, *, episodes: int, seed: int,
                   show_progress: bool = True) -> SharedRollouts:
    """Collect the rollouts that ``paths`` (encoders of one task) share: rendered for
    ``rollout_source``, the actions chosen by ``rollout_policy``."""
    source = rollout_source(paths)
    chosen, warning = rollout_policy([source] + [p for p in paths if p != source], policy)
    rollouts = collect(source, episodes=episodes, policy="random" if chosen is None else str(chosen),
                       seed=seed, show_progress=show_progress)
    return SharedRollouts(rollouts, source, chosen, warning)


def describe_policy(policy: Path | None) -> str:
    """'random actions' or 'policy <path> (deterministic)': what made the rollouts."""
    return "random actions" if policy is None else f"policy {policy} (deterministic)"


def rollout_source(paths: list[Path]) -> Path:
    """The checkpoint whose task settings render shared rollouts: the first cody checkpoint
    (external encoders adapt to its frames), else the first."""
    return next((p for p in paths if not is_external(p)), paths[0])


def require_pixels(enc: LoadedEncoder, path: Path) -> None:
    """Refuse checkpoints without a pixel encoder (state-sac)."""
    if enc.meta["arch"]["type"] != "pixel":
        raise UsageError(f"{path} is a {enc.meta['method']} checkpoint: it has no pixel encoder to analyse")


def cache_path(encoder_path: Path, policy: Path | None, episodes: int, seed: int) -> Path:
    """Where the rollouts of this checkpoint, policy (None: random), episode count and seed are cached."""
    key = external_digest(encoder_path) if is_external(encoder_path) else file_digest(encoder_path)
    name = "random" if policy is None else "trained"
    if policy is not None:
        key += file_digest(policy)
    digest = hashlib.sha256(f"{key}-{name}-{episodes}-{seed}-v{CACHE_VERSION}".encode()).hexdigest()[:16]
    return encoder_path.parent / "analysis" / "cache" / f"rollouts-{name}-{episodes}ep-seed{seed}-{digest}.npz"


def _run_episodes(enc: LoadedEncoder, act: Callable[[np.ndarray], np.ndarray] | None, episodes: int,
                  seed: int, show_progress: bool) -> Rollouts:
    cfg = enc.meta["config"]
    env = make_env(enc.meta["task"], seed=seed, frame_stack=cfg["frame_stack"], image_size=cfg["image_size"],
                   action_repeat=cfg["action_repeat"], episode_length=cfg["episode_length"])
    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {f.name: [] for f in fields(Rollouts)}
    with StepProgress(episodes, description="rollouts (episodes)", enabled=show_progress, training=False) as bar:
        for ep in range(episodes):
            step, obs = env.reset(), []
            while not step.last:
                action = (act(step.obs) if act is not None else
                          rng.uniform(env.action_low, env.action_high)).astype(np.float32)
                obs.append(step.obs)
                cols["frames"].append(step.frame)
                cols["qpos"].append(step.qpos)
                cols["qvel"].append(step.qvel)
                cols["steps"].append(step.step)
                cols["episodes"].append(ep)
                cols["actions"].append(action)
                step = env.step(action)
                cols["rewards"].append(step.reward)
            cols["latents"].append(enc.encode(np.stack(obs)))
            bar.update(ep + 1)
    env.close()
    return Rollouts(
        frames=np.stack(cols["frames"]).astype(np.uint8), latents=np.concatenate(cols["latents"]),
        actions=np.stack(cols["actions"]), rewards=np.asarray(cols["rewards"], dtype=np.float32),
        episodes=np.asarray(cols["episodes"], dtype=np.int64), steps=np.asarray(cols["steps"], dtype=np.int64),
        qpos=np.stack(cols["qpos"]), qvel=np.stack(cols["qvel"]))


def collect(checkpoint: str | os.PathLike, *, episodes: int = 5, policy: str | None = None, seed: int = 0,
            use_cache: bool = True, show_progress: bool = True) -> Rollouts:
    """Run episodes of the checkpoint's task and return every step with its latent.

    Args:
        checkpoint: encoder.pt, or the run folder holding it.
        episodes: number of episodes.
        policy: ``trained`` (the run folder's policy.pt, deterministic actions), ``random``
            (uniform actions), a policy.pt or run folder (its deterministic actions), or None
            (trained when policy.pt exists, else random).
        seed: seed of the environment and of random actions.
        use_cache: read and write ``<run>/analysis/cache/`` (keyed by checkpoint contents,
            policy, episodes and seed).
        show_progress: show a progress bar over episodes.

    Raises:
        CheckpointError: not a readable cody checkpoint.
        UsageError: a state-sac checkpoint, a bad policy choice, a policy of another task or
            observation shape, or episodes < 1.
    """
    path = encoder_file(checkpoint)
    if episodes < 1:
        raise UsageError(f"episodes must be at least 1, got {episodes}")
    enc = load_any_encoder(path)
    require_pixels(enc, path)
    require_renderable(enc, path)
    policy = resolve_policy(path, policy)
    cache = cache_path(path, policy, episodes, seed)
    if use_cache and cache.is_file():
        return Rollouts.from_npz(cache)
    act = None
    if policy is not None:
        pol = load_policy(policy)
        if pol.meta["task"] != enc.meta["task"] or tuple(pol.meta["obs_shape"]) != tuple(enc.meta["obs_shape"]):
            raise UsageError(f"policy {policy} acts on {pol.meta['task']} {tuple(pol.meta['obs_shape'])}, "
                             f"the encoder {path} sees {enc.meta['task']} {tuple(enc.meta['obs_shape'])}")
        act = lambda obs: pol.act(obs, deterministic=True)  # noqa: E731
    rollouts = _run_episodes(enc, act, episodes, seed, show_progress)
    if use_cache:
        atomic_write_bytes(cache, rollouts.to_npz_bytes())
    return rollouts


def stacked_observations(rollouts: Rollouts, frame_stack: int = 3, rows: np.ndarray | None = None) -> np.ndarray:
    """Rebuild the stacked observations (N, 3k, H, W) of the given rows from the stored frames.

    Within an episode the stack holds the k newest frames; at its start the first frame is
    repeated, exactly as the environment's frame stack does.
    """
    rows = np.arange(len(rollouts)) if rows is None else np.asarray(rows)
    parts = [rollouts.frames[rows - np.minimum(k, rollouts.steps[rows])] for k in range(frame_stack - 1, -1, -1)]
    return np.concatenate(parts, axis=1)


def encode_rollouts(rollouts: Rollouts, enc: LoadedEncoder, chunk: int = 512) -> np.ndarray:
    """Latents of every rollout step under another encoder (same observations, fair comparison)."""
    k = enc.meta["config"]["frame_stack"]  # an external encoder resizes the frames to its own size
    out = [enc.encode(stacked_observations(rollouts, k, np.arange(i, min(i + chunk, len(rollouts)))))
           for i in range(0, len(rollouts), chunk)]
    return np.concatenate(out) if out else np.zeros((0, enc.meta["latent_dim"]), dtype=np.float32)
