"""The training loop: collect, update, evaluate, log, checkpoint, snapshot, resume."""

from __future__ import annotations

import errno
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
import torch
from torch import nn

from .version import __version__, source_commit
from .agent import Agent
from .checkpoints import (check_shapes, encoder_arch, encoder_payload, load_snapshot, policy_payload, save_files,
                          snapshot_payload, stores_weights)
from .config import (FIELD_NAMES, RESUMABLE_FIELDS, TrainConfig, config_from_dict, legacy_fields, make_config,
                     resolve_task_settings)
from .device import amp_warning, device_name, precision_info, resolve_device
from .envs import DMCEnv, get_task, make_env
from .errors import CheckpointError, NonFiniteLossError, UsageError, WriteFailedError
from . import runs
from .runs import EVAL_COLUMNS, TRAIN_COLUMNS, CsvLog, truncate_csv
from .episodes import evaluate, run_episode
from .encoders import EncoderSource, find_source, open_encoder, record_source, require_renderable, same_source
from .methods import get_method
from .metrics import MetricAccumulator
from .progress import StepProgress
from .replay import ReplayBuffer
from .replay_files import EpisodeStore, is_episode_state
from .seeding import derived_seeds, rng_state, seed_everything, set_rng_state
from .stopping import StopRequest, parse_duration
from .train_command import TrainCommand  # the options of run_train (torch-free; re-exported)
from .media import record_episode, tensorboard_can_show_videos, write_video

# evaluation videos (video_every): frame side in pixels and playback rate
VIDEO_SIZE, VIDEO_FPS = 256, 30
# what a full disk, a quota or a file-size limit makes a write raise
DISK_FULL = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)
SAC_METRICS = ["losses/critic", "losses/actor", "losses/alpha", "train/alpha", "train/entropy", "train/q_mean"]


@dataclass
class TrainResult:
    """What a finished (or gracefully stopped) run left behind.

    Attributes:
        stopped: None for a run that reached its steps; else why it stopped early (a signal's
            name, ``time limit 2h45m``): its snapshot.pt continues it with ``resume=True``.
        steps: the env steps the run was to reach.
        snapshot_s: seconds the last snapshot took to write.
    """

    run_dir: Path
    env_step: int
    eval_return: float | None
    encoder_path: Path
    policy_path: Path
    stopped: str | None = None
    steps: int = 0
    snapshot_s: float | None = None


@dataclass
class EpisodeInProgress:
    """The training episode under way: enough to re-create it exactly after a snapshot.

    MuJoCo steps deterministically, so the task's RNG state before the episode's reset and the
    actions taken since re-create its physics, frame stack and step counters
    (``DMCEnv.replay_actions``); the replay already holds its frames.
    """

    env_rng: dict
    start_step: int
    actions: list[np.ndarray]
    ret: float = 0.0
    t0: float = 0.0

    def state_dict(self, step: Any, action_dim: int) -> dict[str, Any]:
        """What a snapshot stores (``step``: the env's last Step, whose physics the resume checks)."""
        actions = np.stack(self.actions) if self.actions else np.zeros((0, action_dim), np.float32)
        return {"env_rng": self.env_rng, "start_step": self.start_step, "return": self.ret,
                "actions": torch.from_numpy(actions.astype(np.float32)),
                "qpos": torch.from_numpy(step.qpos.copy()), "qvel": torch.from_numpy(step.qvel.copy())}


def _check_agrees(saved: TrainConfig, name: str, value: Any) -> None:
    """A resumed run keeps its config: refuse ``name=value`` unless a resume may change it."""
    if name not in RESUMABLE_FIELDS and getattr(saved, name) != value:
        raise UsageError(f"cannot resume with {name}={value!r}: the run was started with "
                         f"{name}={getattr(saved, name)!r}")


def check_resume_config(saved: TrainConfig, cfg: TrainConfig,
                        legacy: Iterable[str] = ()) -> TrainConfig:
    """The saved config, with the fields a resume may change taken from ``cfg``.

    Fields named in ``legacy`` (absent from an older config.json) keep the saved run's value.
    """
    for name in saved.to_dict():
        if name not in legacy:
            _check_agrees(saved, name, getattr(cfg, name))
    return replace(saved, **{n: getattr(cfg, n) for n in RESUMABLE_FIELDS})


def resume_config(run_dir: Path, explicit: dict[str, Any]) -> TrainConfig:
    """The config to continue ``run_dir`` with: the saved one, with the options a user gave.

    Options a resume may change (steps, device, progress, tensorboard, video_every) replace the
    saved ones; any other given option must equal the saved value. Options not given keep the
    saved value, so a run started under older defaults continues as it was started.

    Raises:
        UsageError: no config.json, an unknown field, or a given option that contradicts the run.
        CheckpointError: its source encoder (``encoder_init``) missing, or changed since.
    """
    saved, _ = load_run_config(run_dir)
    if saved.encoder_init:  # where its source is now: a moved folder finds it by its relative path
        saved = replace(saved, encoder_init=str(find_source(run_dir, saved.encoder_init)))
    for name, value in explicit.items():
        if name not in FIELD_NAMES:
            raise UsageError(f"unknown config field '{name}'")
        if name in ("task", "method"):
            value = (get_task(value).name if name == "task" else get_method(value).name)
        _check_agrees(saved, name, value)
    return replace(saved, **{k: v for k, v in explicit.items() if k in RESUMABLE_FIELDS})


def load_run_config(run_dir: Path) -> tuple[TrainConfig, dict[str, Any]]:
    """The config.json of an existing run folder, and the fields it predates (with their values)."""
    data = runs.read_json(run_dir, runs.CONFIG)
    return config_from_dict(data), legacy_fields(data)


class Trainer:
    """Owns one run: environments, replay, agent, logs. Use ``train()`` rather than this directly.

    ``cfg`` is a config that ``resolve_task_settings`` returned (``train()`` resolves it once).
    """

    def __init__(self, cfg: TrainConfig, run_dir: Path, resume: bool,
                 callback: Callable[[int], None] | None = None) -> None:
        if not (cfg.action_repeat and cfg.batch_size):
            raise ValueError("Trainer needs a resolved config: pass it through resolve_task_settings")
        self.task, self.method, self.cfg = get_task(cfg.task), get_method(cfg.method), cfg
        self.run_dir, self.callback = run_dir, callback
        self.device = resolve_device(self.cfg.device)
        seeds = derived_seeds(self.cfg.seed)
        seed_everything(self.cfg.seed)
        env_kw = dict(pixels=self.method.pixels, frame_stack=self.cfg.frame_stack,
                      image_size=self.cfg.image_size, action_repeat=self.cfg.action_repeat,
                      episode_length=self.cfg.episode_length)
        self.env = make_env(self.task, seed=seeds["train_env"], **env_kw)
        try:
            self.eval_env = make_env(self.task, seed=seeds["eval_env"], render_size=VIDEO_SIZE, **env_kw)
            self._build(seeds, resume)
        except BaseException:  # a failed start closes the environments it made
            self.env.close()
            if hasattr(self, "eval_env"):
                self.eval_env.close()
            raise

    def _build(self, seeds: dict[str, int], resume: bool) -> None:
        """The rest of ``__init__``, once the environments exist."""
        source = open_encoder(self.cfg.encoder_init) if self.cfg.encoder_init else None
        frozen = self._frozen_encoder(source)
        # a source whose weights are copied decides the encoder's output (a tanh or not), as trained
        tanh = encoder_arch(source.encoder).get("tanh", False) if source is not None and frozen is None else None
        self.agent = Agent(self.cfg, self.env.obs_shape, self.env.action_dim, self.device, encoder=frozen,
                           encoder_tanh=tanh)
        # a frozen encoder's latents never change: encode each observation once, on arrival
        self.replay = ReplayBuffer(self.cfg.replay_capacity, self.env.item_shape, self.env.item_dtype,
                                   self.env.action_dim, self.env.frame_stack, device=self.device,
                                   seed=seeds["replay"],
                                   latent_dim=self.agent.encoder.latent_dim if self.agent.caches_latents else 0)
        self.replay_store = EpisodeStore(self.run_dir / runs.REPLAY)  # completed episodes, written once
        if source is not None and frozen is None:
            self._init_encoder(source)
        self.action_rng = np.random.default_rng(seeds["train_env"])
        self.env_step, self.episode, self.next_eval, self.wall_offset = 0, 0, 0, 0.0
        self.last_eval: float | None = None
        self.last_eval_step = -1
        self.metrics = MetricAccumulator()
        self.ep: EpisodeInProgress | None = None
        self._saved_episode: dict[str, Any] | None = None  # a resumed snapshot's episode in progress
        self.recorded_snapshot_s: float | None = None
        self.snapshot_s: float | None = None
        self._eval_s = 0.0
        if resume:
            self._restore()
        self._t0 = time.perf_counter()
        self._open_logs()

    def _frozen_encoder(self, source: EncoderSource | None) -> nn.Module | None:
        """The module the agent holds in place of its own encoder: a frozen-only source's
        (behind its adapter); None for none, or for a source whose weights it copies."""
        if source is None or source.trainable:
            return None
        if not self.cfg.freeze_encoder:
            raise UsageError(f"{source.path} is an external encoder ({source.label}): it trains frozen only "
                             "(no --finetune)")
        require_renderable(source)
        return source.training_module()

    def _init_encoder(self, source: EncoderSource) -> None:
        """Copy a source's weights into the agent's encoder, refusing another architecture."""
        theirs, mine = encoder_arch(source.encoder), encoder_arch(self.agent.encoder)
        if theirs != mine:
            raise UsageError(f"{source.path}: its encoder ({theirs}) does not fit this run's ({mine})")
        self.agent.load_encoder_weights(source.encoder.state_dict())

    # files
    def _train_columns(self) -> list[str]:
        aux = ["losses/aux_total"] + [f"losses/{o}" for o in self.method.objectives] if self.method.objectives else []
        return TRAIN_COLUMNS + SAC_METRICS + aux

    def _open_logs(self) -> None:
        self.train_log = CsvLog(self.run_dir / runs.TRAIN_CSV, self._train_columns())
        self.eval_log = CsvLog(self.run_dir / runs.EVAL_CSV, EVAL_COLUMNS)
        self.tb = None
        if self.cfg.tensorboard:
            from torch.utils.tensorboard import SummaryWriter
            self.tb = SummaryWriter(str(runs.tb_dir(self.run_dir)), purge_step=self.env_step + 1 if self.env_step else None)
        # evaluation videos go to TensorBoard too when it can show them (torch needs moviepy 1.x)
        self.tb_video = self.tb is not None and self.cfg.video_every != 0 and tensorboard_can_show_videos()

    def close(self) -> None:
        self.train_log.close()
        self.eval_log.close()
        if self.tb is not None:
            self.tb.close()
        self.env.close()
        self.eval_env.close()

    def wall_time(self) -> float:
        return self.wall_offset + time.perf_counter() - self._t0

    def _meta(self) -> dict:
        return {"task": self.task.name, "method": self.method.name, "env_step": self.env_step,
                "seed": self.cfg.seed, "action_dim": self.env.action_dim, "config": self.cfg.to_dict(),
                "cody_tools_version": __version__, "torch_version": str(torch.__version__)}

    def save_checkpoints(self) -> None:
        """encoder.pt, policy.pt and snapshot.pt, written all or nothing: a write that fails
        (a full disk) keeps the previous three and stops the run (WriteFailedError).

        The replay's completed episodes go to replay/ first, once each; the snapshot lists them.
        The snapshot may be taken mid-episode: it holds the episode in progress (its actions,
        return and the metrics summed so far), so a resume continues exactly.
        """
        t0 = time.perf_counter()
        self.replay_store.flush(self.replay)
        replay = self.replay_store.state(self.replay)
        save_files(self.checkpoint_files(replay))
        self.replay_store.prune(replay)
        self.snapshot_s = time.perf_counter() - t0

    def checkpoint_files(self, replay: dict[str, Any]) -> list[tuple[Path, dict[str, Any]]]:
        """(path, payload) of encoder.pt (unless the encoder is external), policy.pt and
        snapshot.pt, the snapshot holding ``replay`` as the replay's part."""
        agent, meta = self.agent, self._meta()
        files = []
        if stores_weights(agent.encoder):  # an external encoder stays in its own file
            files.append((self.run_dir / runs.ENCODER, encoder_payload(agent.encoder, meta, agent.checkpoint_extras())))
        files.append((self.run_dir / runs.POLICY, policy_payload(agent.encoder, agent.actor, meta)))
        files.append((self.run_dir / runs.SNAPSHOT, snapshot_payload({
            "config": self.cfg.to_dict(), "env_step": self.env_step, "episode": self.episode,
            "next_eval": self.next_eval, "wall_time": self.wall_time(), "last_eval": self.last_eval,
            "last_eval_step": self.last_eval_step,
            "agent": agent.state_dict(), "replay": replay, "rng": rng_state(),
            "action_rng": self.action_rng.bit_generator.state,
            "env_rng": {"train": self.env.random_state(), "eval": self.eval_env.random_state()},
            **self._episode_state(),
        })))
        return files

    def _episode_state(self) -> dict[str, Any]:
        """The snapshot's part for the episode in progress (none before the first one began)."""
        if self.ep is None:
            return {}
        return {"episode_in_progress": self.ep.state_dict(self.step, self.env.action_dim),
                "metrics": self.metrics.state_dict(),
                "last_snapshot_s": self.snapshot_s if self.snapshot_s is not None else self.recorded_snapshot_s}

    def _restore(self) -> None:
        path = self.run_dir / runs.SNAPSHOT
        snap = load_snapshot(path)
        try:
            check_shapes(self.agent.state_dict(), snap["agent"], path, "agent")
            self.agent.load_state_dict(snap["agent"])
            if is_episode_state(snap["replay"]):
                self.replay_store.restore(self.replay, snap["replay"])
            else:  # a whole-replay snapshot, as written before episode files
                self.replay.load_state_dict(snap["replay"])
        except CheckpointError:
            raise
        except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
            raise CheckpointError(f"{path}: does not fit this run ({first})") from None
        set_rng_state(snap["rng"])
        self.action_rng.bit_generator.state = snap["action_rng"]
        self.env.set_random_state(snap["env_rng"]["train"])
        self.eval_env.set_random_state(snap["env_rng"]["eval"])
        self.env_step, self.episode = int(snap["env_step"]), int(snap["episode"])
        self.next_eval, self.wall_offset = int(snap["next_eval"]), float(snap["wall_time"])
        self.last_eval, self.last_eval_step = snap["last_eval"], int(snap["last_eval_step"])
        # snapshots before 0.3 hold no episode in progress: the run then begins a new one
        self._saved_episode = snap.get("episode_in_progress")
        if "metrics" in snap:
            self.metrics.load_state_dict(snap["metrics"], self.device)
        self.recorded_snapshot_s = snap.get("last_snapshot_s")
        for name in (runs.TRAIN_CSV, runs.EVAL_CSV):
            truncate_csv(self.run_dir / name, self.env_step)

    # loop
    def _video_due(self) -> bool:
        """Whether this evaluation is recorded: the last one unless video_every is 0, and with
        video_every N > 0 also those at steps 0, N*eval_every, 2N*eval_every, ..."""
        every = self.cfg.video_every
        if every == 0:
            return False
        if self.env_step >= self.cfg.steps:
            return True
        return every > 0 and (self.next_eval // self.cfg.eval_every) % every == 0

    def _record_video(self, env: DMCEnv, act: Callable[[np.ndarray], np.ndarray]) -> float:
        """Play the first evaluation episode into videos/eval_<step>.mp4 (and TensorBoard); its return."""
        frames: list[np.ndarray] = []

        def produce(write: Callable[[np.ndarray], None]) -> float:
            def keep(frame: np.ndarray) -> None:
                write(frame)
                if self.tb_video:
                    frames.append(frame)
            return record_episode(env, act, VIDEO_SIZE, keep)

        ret = write_video(runs.eval_video(self.run_dir, self.env_step), VIDEO_FPS, produce)
        if frames:
            video = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).unsqueeze(0)  # (1, T, 3, H, W)
            self.tb.add_video("eval/video", video, self.env_step, fps=VIDEO_FPS)
        return ret

    def _evaluate(self) -> None:
        # a video records the first episode itself: the evaluation's returns are the same either way
        first = self._record_video if self._video_due() else run_episode
        mean, std = evaluate(self.eval_env, lambda o: self.agent.act(o, deterministic=True),
                             self.cfg.eval_episodes, first)
        self.last_eval, self.last_eval_step = mean, self.env_step
        row = {"step": self.env_step, "return_mean": mean, "return_std": std,
               "episodes": self.cfg.eval_episodes, "wall_time": round(self.wall_time(), 3)}
        self.eval_log.write(row)
        if self.tb is not None:
            self.tb.add_scalar("eval/return_mean", mean, self.env_step)
        while self.next_eval <= self.env_step:
            self.next_eval += self.cfg.eval_every
        self.save_checkpoints()

    def _end_episode(self) -> None:
        """Log the episode in progress, which just ended (train.csv, TensorBoard)."""
        ep_return, metrics = self.ep.ret, self.metrics.summary()
        rate = (self.env_step - self.ep.start_step) / max(time.perf_counter() - self.ep.t0, 1e-9)
        row = {"step": self.env_step, "episode": self.episode, "episode_return": ep_return,
               "wall_time": round(self.wall_time(), 3), "steps_per_s": round(rate, 2), **metrics}
        self.train_log.write(row)
        if self.tb is not None:
            self.tb.add_scalar("charts/episode_return", ep_return, self.env_step)
            self.tb.add_scalar("charts/steps_per_s", rate, self.env_step)
            for name, value in metrics.items():
                self.tb.add_scalar(name, value, self.env_step)
        self.episode += 1

    def _latent(self, obs: np.ndarray) -> np.ndarray | None:
        """The frozen encoder's latent of ``obs`` when latents are cached, else None."""
        return self.agent.encode(obs) if self.agent.caches_latents else None

    def _act(self, obs: np.ndarray, latent: np.ndarray | None = None) -> np.ndarray:
        if self.env_step < self.cfg.init_steps:
            return self.action_rng.uniform(self.env.action_low, self.env.action_high).astype(np.float32)
        action = self.agent.act(obs, latent=latent).astype(np.float32)
        if not np.isfinite(action).all():
            # a NaN in the networks shows here first: name the loss that caused it
            self.metrics.check_finite()
            raise NonFiniteLossError("policy action", self.env_step)
        return action

    def _label(self) -> str:
        label = f"{self.task.name} {self.method.name}"
        if self.cfg.encoder_init:
            label += " on a frozen encoder" if self.cfg.freeze_encoder else " from a trained encoder"
        return label

    def _begin_episode(self) -> None:
        """Reset the env and start an episode in the replay."""
        self.ep = EpisodeInProgress(self.env.random_state(), self.env_step, [], 0.0, time.perf_counter())
        self.step = self.env.reset()
        self.z = self._latent(self.step.obs)
        self.replay.start_episode(self.step.item, self.z)
        self.replay_store.flush(self.replay)  # the episode that just ended goes to its file

    def _continue_episode(self, saved: dict[str, Any], bar: StepProgress) -> None:
        """Re-create the episode a snapshot was taken in (its frames are in the replay already)."""
        after = self.env.random_state()  # what the task's RNG is now: the reset drew from it already
        actions = list(saved["actions"].numpy())
        self.ep = EpisodeInProgress(saved["env_rng"], int(saved["start_step"]), actions, float(saved["return"]),
                                    time.perf_counter())
        self.step = self.env.replay_actions(saved["env_rng"], actions)
        self.env.set_random_state(after)
        if not (np.array_equal(self.step.qpos, saved["qpos"].numpy())
                and np.array_equal(self.step.qvel, saved["qvel"].numpy())):
            bar.note("note: the episode in progress re-simulated to another physics state than it was stopped "
                     "in (another MuJoCo build or CPU?): the run continues from it, no longer bit-exact")
        self.z = self._latent(self.step.obs)

    def _agent_step(self) -> None:
        """Act, step the env, store the transition, update, and end the episode when it is over."""
        action = self._act(self.step.obs, self.z)
        self.step = self.env.step(action)
        self.ep.actions.append(action)
        self.env_step += self.env.action_repeat
        self.ep.ret += self.step.reward
        self.z = self._latent(self.step.obs)
        self.replay.add(action, self.step.reward, self.step.discount, self.step.item, self.z)
        if self.env_step >= self.cfg.init_steps:
            self.metrics.add(self.agent.update(self.replay.sample(self.cfg.batch_size)), self.env_step)
        if self.step.last:
            self._end_episode()
            self._begin_episode()

    def _eval_unless_stopping(self, stop: StopRequest) -> bool:
        """Evaluate (and snapshot) unless the stop is due before an evaluation's time; True when
        it ran. A run stopped here evaluates first when it resumes."""
        if stop.due(upcoming_s=self._eval_s):
            return False
        t0 = time.perf_counter()
        self.metrics.check_finite()
        self._evaluate()
        self._eval_s = time.perf_counter() - t0
        stop.note_snapshot(self.snapshot_s)
        return True

    def _stopped(self, stop: StopRequest) -> TrainResult:
        """Snapshot at once and report the stop."""
        self.save_checkpoints()
        stop.note_snapshot(self.snapshot_s)
        return self._result(stop.reason)

    def _result(self, stopped: str | None = None) -> TrainResult:
        return TrainResult(self.run_dir, self.env_step, self.last_eval, self.run_dir / runs.ENCODER,
                           self.run_dir / runs.POLICY, stopped, self.cfg.steps, self.snapshot_s)

    def run(self, stop: StopRequest | None = None) -> TrainResult:
        """Train to ``cfg.steps``, or until ``stop`` is due (then snapshot at once and return
        with ``stopped`` set)."""
        cfg = self.cfg
        stop = stop if stop is not None else StopRequest()
        stop.check_limit(self.recorded_snapshot_s)
        with StepProgress(cfg.steps, self.env_step, self._label(), cfg.progress) as bar:
            if self.tb is not None and cfg.video_every != 0 and not self.tb_video:
                bar.note(f"note: evaluation videos go to {self.run_dir / runs.VIDEOS} only: TensorBoard "
                         "shows them with moviepy 1.x installed (pip install 'moviepy<2')")
            if self._saved_episode is not None:
                self._continue_episode(self._saved_episode, bar)
            else:
                self._begin_episode()
            if self.env_step >= self.next_eval and not self._eval_unless_stopping(stop):
                return self._stopped(stop)
            while self.env_step < cfg.steps:
                if stop.due():
                    return self._stopped(stop)
                t0 = time.perf_counter()
                self._agent_step()
                stop.note_step(time.perf_counter() - t0)
                if self.env_step >= self.next_eval:
                    self._eval_unless_stopping(stop)  # when stopping, the next round's check stops
                bar.update(self.env_step, self.last_eval)
                if self.callback is not None:
                    self.callback(self.env_step)
            self.metrics.check_finite()
            if self.last_eval_step != self.env_step and not self._eval_unless_stopping(stop):
                return self._stopped(stop)
            bar.update(self.env_step, self.last_eval)
        return self._result()


def train(cfg: TrainConfig, run_dir: str | Path | None = None, *, resume: bool = False,
          force: bool = False, callback: Callable[[int], None] | None = None,
          stop: StopRequest | None = None) -> TrainResult:
    """Train one agent and write its run folder.

    Args:
        cfg: the run's config (``make_config``).
        run_dir: output folder; default ``checkpoints/<task>-<method>-seed<N>``.
        resume: continue from the folder's ``snapshot.pt``; only ``steps``, ``device``,
            ``progress``, ``tensorboard`` and ``video_every`` may differ from the saved config.
        force: delete an existing folder first. Without resume or force an existing
            folder is an error.
        callback: called with the env step after every agent step (tests use it to interrupt).
        stop: a graceful stop (``stopping.StopRequest``: a time limit, SIGTERM, SIGUSR1, a first
            Ctrl-C; its handlers are installed while the run trains). When it is due the run
            finishes its agent step, writes a snapshot at once and returns with ``stopped`` set.

    Raises:
        UsageError: bad config, or a clash with the run folder (RunLockedError: another live
            process writes it).
        NonFiniteLossError: a loss became NaN or infinite.
        WriteFailedError: a file could not be written (a full disk): the run stopped, the
            previous checkpoints and snapshot are kept.
        CheckpointError: a snapshot to resume that is damaged or does not fit the run.
    """
    _, _, resolved = resolve_task_settings(cfg)
    run_dir = Path(run_dir) if run_dir is not None else runs.run_dir(resolved.task, resolved.method, resolved.seed)
    with runs.writer_lock(run_dir):  # one writer per run folder, taken before anything is read or removed
        try:
            return _train_locked(resolved, run_dir, resume, force, callback, stop)
        except OSError as exc:  # a log or a video a full disk refused: one line, the checkpoints kept
            if exc.errno not in DISK_FULL:
                raise
            raise WriteFailedError(f"could not write {exc.filename or run_dir}: {exc.strerror or exc}; the run "
                                   "stopped with its last checkpoints kept: continue it with --resume") from None


def _train_locked(resolved: TrainConfig, run_dir: Path, resume: bool, force: bool,
                  callback: Callable[[int], None] | None, stop: StopRequest | None = None) -> TrainResult:
    """``train``'s body, while this process holds the run folder's writer lock.

    A new run that stops before its first snapshot (a damaged source, no EGL at the first
    evaluation, an interrupt) removes what it wrote: the same command then starts it again.
    """
    runs.prepare(run_dir, resume, force)
    try:
        return _train_prepared(resolved, run_dir, resume, callback, stop)
    except BaseException:
        if not resume and not (run_dir / runs.SNAPSHOT).is_file():
            runs.discard_failed_start(run_dir)
        raise


def _train_prepared(resolved: TrainConfig, run_dir: Path, resume: bool,
                    callback: Callable[[int], None] | None, stop: StopRequest | None = None) -> TrainResult:
    """``_train_locked``'s body once the folder is ready: config, run info, the trainer."""
    if resume:
        saved, legacy = load_run_config(run_dir)
        for name, value in legacy.items():
            print(f"note: {run_dir / 'config.json'} predates the field {name}; this run continues "
                  f"with {name}={value}, as it was trained", file=sys.stderr)
        resolved = check_resume_config(saved, same_source(run_dir, saved.encoder_init, resolved), legacy)
    elif resolved.encoder_init:
        record_source(run_dir, resolved.encoder_init)
    runs.write_json(run_dir, runs.CONFIG, resolved.to_dict())
    device = resolve_device(resolved.device)
    precision = precision_info(device, resolved.amp)
    if resolved.amp and (warning := amp_warning(device, precision["cpu"])):
        print(warning, file=sys.stderr)
    runs.write_json(run_dir, runs.RUN_INFO, {
        "device": str(device), "device_name": device_name(device), "torch": str(torch.__version__),
        "cody_tools": __version__, "threads": torch.get_num_threads(), **precision, **source_commit()})
    # the source where it is now (a moved folder finds it by its relative path and digest)
    where = str(find_source(run_dir, resolved.encoder_init)) if resume and resolved.encoder_init else None
    trainer = Trainer(replace(resolved, encoder_init=where) if where else resolved, run_dir, resume, callback)
    try:
        if stop is None:
            return trainer.run()
        with stop:
            return trainer.run(stop)
    finally:
        trainer.close()


# `cody train` --------------------------------------------------------------------------------------
def run_train(cmd: TrainCommand) -> TrainResult:
    """`cody train`: a new run from ``cmd.preset`` and the fields given, or ``--resume`` of a run
    folder with its saved config (fields given must agree, except the resumable ones)."""
    cmd.validate()
    stop = StopRequest(parse_duration(cmd.time_limit) if cmd.time_limit else None)
    stop.check_limit()
    given = cmd.given()
    if not cmd.resume:
        return train(make_config(cmd.preset, **given), cmd.run_dir, force=cmd.force, stop=stop)
    named = {k: given.get(k, getattr(TrainConfig(), k)) for k in ("task", "method", "seed")}
    folder = Path(cmd.run_dir) if cmd.run_dir else runs.run_dir(get_task(named["task"]).name, named["method"],
                                                                named["seed"])
    # a snapshot to resume from, checked without touching the folder: it may have a live writer,
    # whose lock train() takes before anything is completed or removed
    runs.check_resumable(folder)
    return train(resume_config(folder, given), folder, resume=True, stop=stop)
