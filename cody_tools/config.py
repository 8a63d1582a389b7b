"""Configuration of a training run: one dataclass, documented per field, plus presets.

Every field carries a ``help`` text; the CLI turns each field into an option and
``docs/training.md`` lists them all (a test keeps the page in step with this file).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .device import resolve_device
from .errors import UsageError
from .method_table import MethodSpec, get_method
from .options import SEED, check_fields, option
from .tasks import TASKS, TaskSpec, get_task

if TYPE_CHECKING:
    from .losses import Objective


def _f(default: Any, help: str, group: str, **rule: Any) -> Any:
    return option(default, help, group=group, **rule)


POSITIVE = {"low": 1}
NON_NEGATIVE = {"low": 0}
RATE = {"above": 0}
FRACTION = {"above": 0, "high": 1}
ENCODER_UPDATES = ("separate", "joint")


@dataclass
class TrainConfig:
    """Everything that defines one training run. Defaults are the paper's values."""

    # run
    task: str = _f("cartpole-swingup", f"Task name `domain-task`: {', '.join(TASKS)}.", "run", check=get_task)
    method: str = _f("cody", "cody, non-tem, non-pred, non-mv, curl, pixel-sac (vanilla), rad (pixel-sac + random shifts), state-sac or sac-ae (SAC + a pixel decoder, Yarats et al. 2019).", "run", check=get_method)
    seed: int = _f(1, "Seed of networks, replay sampling and environments.", "run", **SEED)
    steps: int = _f(500_000, "Training budget in environment steps (simulator frames).", "run", **NON_NEGATIVE)
    device: str = _f("auto", "auto (CUDA when available), cpu or cuda.", "run", check=resolve_device)
    # environment
    action_repeat: int = _f(0, "Frames per agent step; 0 = the task's value from the paper.", "env", low=0, high=100)
    episode_length: int = _f(1000, "Episode length in environment steps.", "env", **POSITIVE)
    frame_stack: int = _f(3, "Number of stacked RGB frames per observation.", "env", low=1, high=16)
    image_size: int = _f(84, "Rendered frame height and width in pixels.", "env", low=16, high=512)
    # replay and schedule
    batch_size: int = _f(0, "Minibatch size; 0 = the task's value from the paper.", "schedule", **NON_NEGATIVE)
    replay_capacity: int = _f(100_000, "Replay capacity in transitions.", "schedule", **POSITIVE)
    init_steps: int = _f(1000, "Environment steps of uniform random actions before updates start.", "schedule", **NON_NEGATIVE)
    eval_every: int = _f(10_000, "Evaluate (and checkpoint) every this many environment steps.", "schedule", **POSITIVE)
    eval_episodes: int = _f(10, "Episodes per evaluation, deterministic (mean) actions.", "schedule", **POSITIVE)
    aug_pad: int = _f(4, "Random shift augmentation range in pixels ([-pad, pad]).", "schedule", low=0, high=32)
    augment: bool = _f(False, "Random shifts in the SAC update also for a pixel method that does not shift by default (pixel-sac, sac-ae); methods that shift always do.", "schedule")
    # networks
    latent_dim: int = _f(50, "Size of the encoder output z.", "networks", **POSITIVE)
    num_filters: int = _f(32, "Channels of each of the 4 conv layers (3x3; strides 2,1,1,1).", "networks", **POSITIVE)
    hidden_dim: int = _f(1024, "Hidden width of actor and critic MLPs.", "networks", **POSITIVE)
    action_embed_dim: int = _f(16, "Size of the action encoder output c.", "networks", **POSITIVE)
    action_hidden_dim: int = _f(512, "Hidden width of the action encoder.", "networks", **POSITIVE)
    transition_hidden_dim: int = _f(1024, "Hidden width of the transition model.", "networks", **POSITIVE)
    dynamics_layernorm: bool = _f(True, "LayerNorm on action-encoder and transition outputs (authors' code).", "networks")
    actor_log_std_min: float = _f(-10.0, "Lower bound of the policy's log standard deviation.", "networks",
                                     low=-50, high=10)
    actor_log_std_max: float = _f(2.0, "Upper bound of the policy's log standard deviation.", "networks",
                                     low=-50, high=10)
    # optimisation
    actor_lr: float = _f(1e-3, "Actor learning rate (rho_a).", "optim", **RATE)
    critic_lr: float = _f(1e-3, "Critic learning rate (rho_c); also the encoder's step size for the critic loss.", "optim", **RATE)
    aux_lr: float = _f(1e-3, "Auxiliary learning rate (rho_e): encoder (auxiliary loss), action encoder, transition model, bilinear W. 1e-3 is the authors' launcher and CURL's value; the paper's table prints 1e-5.", "optim", **RATE)
    encoder_update: str = _f("separate", "separate: the encoder takes two Adam steps per update, rho_c on grad L_Q and rho_e on grad L_aux, each in its own optimiser (paper Algorithm 1); joint: one Adam step on grad L_Q + (rho_e/rho_c) grad L_aux (a cheaper approximation, not the paper's).", "optim", choices=lambda: ENCODER_UPDATES)
    alpha_lr: float = _f(1e-4, "Temperature learning rate.", "optim", **RATE)
    alpha_beta: float = _f(0.5, "Adam beta1 of the temperature optimiser.", "optim", low=0, high=0.999)
    init_temperature: float = _f(0.1, "Initial SAC temperature alpha.", "optim", **RATE)
    discount: float = _f(0.99, "Discount factor gamma.", "optim", low=0, high=1)
    critic_tau: float = _f(0.01, "EMA coefficient of the target Q-functions (tau_Q).", "optim", **FRACTION)
    encoder_tau: float = _f(0.05, "EMA coefficient of the target encoder (tau_e).", "optim", **FRACTION)
    transition_tau: float = _f(0.05, "EMA coefficient of the target transition model (paper 0.05; authors' code 0.005).", "optim", **FRACTION)
    target_update_freq: int = _f(2, "Update all target networks every this many gradient steps.", "optim", **POSITIVE)
    actor_update_freq: int = _f(2, "Update actor and temperature every this many gradient steps.", "optim", **POSITIVE)
    amp: bool = _f(False, "bfloat16 autocast for network passes (CUDA, or CPUs with AMX/AVX-512 BF16); losses and optimiser stay float32.", "optim")
    compile: bool = _f(False, "torch.compile the networks (minutes of compilation first; for long runs).", "optim")
    # auxiliary weights
    mvmi_weight: float = _f(1.0, "Weight of the multi-view InfoNCE loss L_MVMI.", "aux", **NON_NEGATIVE)
    tmi_weight: float = _f(100.0, "lambda: weight of the temporal InfoNCE loss L_TMI.", "aux", **NON_NEGATIVE)
    pred_weight: float = _f(1000.0, "eta: weight of the latent prediction loss L_pred.", "aux", **NON_NEGATIVE)
    curl_weight: float = _f(1.0, "Weight of CURL's contrastive loss.", "aux", **NON_NEGATIVE)
    decoder_lr: float = _f(1e-3, "sac-ae: learning rate of the decoder (the encoder's step on the reconstruction loss is --aux-lr, 1e-3 as in SAC-AE).", "aux", **RATE)
    decoder_latent_lambda: float = _f(1e-6, "sac-ae: weight of the latent penalty, the batch mean of 0.5 * sum(z^2), in the reconstruction loss.", "aux", **NON_NEGATIVE)
    decoder_weight_lambda: float = _f(1e-7, "sac-ae: Adam weight decay of the decoder's parameters (only the decoder's).", "aux", **NON_NEGATIVE)
    # transfer
    encoder_init: str = _f("", "encoder.pt whose weights initialise the encoder (transfer); empty = random init.", "transfer",
                          empty_ok=True, path="in")
    freeze_encoder: bool = _f(False, "Keep the encoder fixed: no gradient, eval mode, in no optimiser; it is also the critic's target encoder.", "transfer")
    # output
    tensorboard: bool = _f(True, "Write TensorBoard event files into the run folder.", "output")
    progress: bool = _f(True, "Show a progress bar on stderr (plain lines each minute and each eval when it is not a terminal).", "output")
    video_every: int = _f(-1, "Evaluation videos (the first evaluation episode, 256 px, videos/eval_<step>.mp4, and TensorBoard with moviepy): -1 = at the last evaluation only; 0 = none; N > 0 = every N-th evaluation (steps 0, N*eval_every, 2N*eval_every, ...) and the last.", "output", low=-1)

    def validate(self) -> None:
        """Raise UsageError on the first field that is not allowed (task and method names
        included); a config that passes is one ``train`` runs."""
        self.resolved()

    def resolved(self) -> "TrainConfig":
        """This config, validated, with the task's action repeat and batch size where they are 0
        and the task's canonical name.

        Raises:
            UsageError: see ``validate``.
        """
        check_fields(self)  # each field's declared type and rule (options.py), task and method names included
        task = get_task(self.task)
        if self.augment and not get_method(self.method).pixels:
            raise UsageError(f"--augment shifts pixels; {self.method} sees the proprioceptive state")
        if self.actor_log_std_min >= self.actor_log_std_max:
            raise UsageError(f"--actor-log-std-min must be below --actor-log-std-max, got "
                             f"{self.actor_log_std_min} and {self.actor_log_std_max}")
        cfg = dataclasses.replace(self, task=task.name, action_repeat=self.action_repeat or task.action_repeat,
                                  batch_size=self.batch_size or task.batch_size)
        if cfg.episode_length % cfg.action_repeat:
            raise UsageError(f"episode_length {cfg.episode_length} is not a multiple of action_repeat "
                             f"{cfg.action_repeat}")
        return cfg

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-compatible dict of every field."""
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


PRESETS: dict[str, dict[str, Any]] = {
    # the paper's setting: every default as it is
    "paper": {},
    # a few minutes on 2 CPU cores: same networks, small budget and batch
    "smoke": {
        "steps": 3000,
        "batch_size": 32,
        "replay_capacity": 10_000,
        "init_steps": 1000,
        "eval_every": 1000,
        "eval_episodes": 2,
    },
    # about an hour on 2 CPU cores (add --amp on CPUs with AMX/AVX-512 BF16): the paper's
    # networks, a 100K-step budget, batch 64; made the shipped cartpole-balance checkpoints
    "cpu": {
        "steps": 100_000,
        "batch_size": 64,
        "replay_capacity": 100_000,
        "init_steps": 1000,
        "eval_every": 5000,
        "eval_episodes": 5,
    },
}

# said at the end of a run made with the preset: what its numbers can and cannot be read as
PRESET_NOTES: dict[str, str] = {
    "smoke": "smoke preset: a pipeline check (a few thousand env steps, small batch), not a result; "
             "use --preset cpu or paper for numbers",
}

FIELD_NAMES = tuple(f.name for f in dataclasses.fields(TrainConfig))
# fields a resumed run may change; every other field must match the saved config
RESUMABLE_FIELDS = ("steps", "device", "progress", "tensorboard", "video_every")
# what a config.json written before a field existed meant by it (the behaviour of that version)
# (before `augment`, a method shifted its inputs exactly when its method table says so: False)
LEGACY_VALUES: dict[str, Any] = {"encoder_update": "joint", "augment": False}
# fields of older versions under their new names
RENAMED: dict[str, str] = {"encoder_lr": "aux_lr"}


def objective_weight(cfg: TrainConfig, objective: Objective) -> float:
    """The weight of ``objective`` in ``cfg``: its ``weight_field``, or its fixed ``default_weight``.

    Raises:
        UsageError: a ``weight_field`` that is not a TrainConfig field (a misspelt one would
            otherwise train with a silent default).
    """
    if objective.weight_field is None:
        return float(objective.default_weight)
    if objective.weight_field not in FIELD_NAMES:
        weights = ", ".join(n for n in FIELD_NAMES if n.endswith("_weight"))
        raise UsageError(f"objective '{objective.name}': weight_field '{objective.weight_field}' is not a "
                         f"TrainConfig field ({weights}); name one, or None for a fixed default_weight")
    return float(getattr(cfg, objective.weight_field))


def _named_field(objective: Objective, role: str, name: str) -> str:
    """``name`` when it is a TrainConfig field; UsageError naming the objective otherwise."""
    if name not in FIELD_NAMES:
        raise UsageError(f"objective '{objective.name}': {role} '{name}' is not a TrainConfig field")
    return name


def objective_settings(cfg: TrainConfig, objective: Objective) -> dict[str, float]:
    """The values of ``objective.setting_fields`` in ``cfg`` (what its head is built with).

    Raises:
        UsageError: a setting field that is not a TrainConfig field.
    """
    return {n: getattr(cfg, _named_field(objective, "setting field", n)) for n in objective.setting_fields}


def objective_optimiser(cfg: TrainConfig, objective: Objective) -> dict[str, float]:
    """Adam options of the parameters of ``objective``'s head: ``lr`` (its ``lr_field``, else
    ``aux_lr``) and ``weight_decay`` (its ``weight_decay_field``, else 0).

    Raises:
        UsageError: a field that is not a TrainConfig field.
    """
    lr = getattr(cfg, _named_field(objective, "lr_field", objective.lr_field)) if objective.lr_field else cfg.aux_lr
    wd = objective.weight_decay_field
    return {"lr": float(lr),
            "weight_decay": float(getattr(cfg, _named_field(objective, "weight_decay_field", wd))) if wd else 0.0}


def check_objectives(objectives: dict[str, Objective]) -> None:
    """Refuse any objective that names a field TrainConfig lacks: its weight field (see
    ``objective_weight``), a setting or an optimiser field."""
    cfg = TrainConfig()
    for objective in objectives.values():
        objective_weight(cfg, objective)
        objective_settings(cfg, objective)
        objective_optimiser(cfg, objective)


def resolve_task_settings(cfg: TrainConfig) -> tuple[TaskSpec, MethodSpec, TrainConfig]:
    """The task, the method and ``cfg.resolved()``: what the training loop starts from."""
    return get_task(cfg.task), get_method(cfg.method), cfg.resolved()



def field_docs() -> list[tuple[str, str, Any, str, str]]:
    """(name, type, default, group, help) of every TrainConfig field, in order."""
    out = []
    for f in dataclasses.fields(TrainConfig):
        tname = f.type if isinstance(f.type, str) else f.type.__name__
        out.append((f.name, tname, f.default, f.metadata["group"], f.metadata["help"]))
    return out


def make_config(preset: str = "paper", **overrides: Any) -> TrainConfig:
    """Build a config from a preset and field overrides.

    Args:
        preset: a key of ``PRESETS``.
        **overrides: field values that replace the preset's; ``None`` values are ignored.

    Raises:
        UsageError: unknown preset or field.
    """
    if preset not in PRESETS:
        raise UsageError(f"unknown preset '{preset}'; choose one of: {', '.join(PRESETS)}")
    values = dict(PRESETS[preset])
    for key, value in overrides.items():
        if key in RENAMED:
            raise UsageError(f"config field '{key}' is now called '{RENAMED[key]}'")
        if key not in FIELD_NAMES:
            raise UsageError(f"unknown config field '{key}'; known fields: {', '.join(FIELD_NAMES)}")
        if value is not None:
            values[key] = value
    return TrainConfig(**values)


def preset_of(data: dict[str, Any]) -> str:
    """The preset whose settings a saved config has, its step budget aside, or ``custom``.

    A preset's batch size of 0 means the task's own, so it is compared as that.
    """
    keys = sorted({k for values in PRESETS.values() for k in values} - {"steps"})
    defaults = TrainConfig()
    task = TASKS.get(data.get("task", ""))
    for name, values in PRESETS.items():
        want = {k: values.get(k, getattr(defaults, k)) for k in keys}
        if want.get("batch_size") == 0 and task is not None:
            want["batch_size"] = task.batch_size
        if all(data.get(k) == v for k, v in want.items()):
            return name
    return "custom"


def legacy_fields(data: dict[str, Any]) -> dict[str, Any]:
    """Fields a saved config lacks because it predates them, with the value that version used."""
    return {k: v for k, v in LEGACY_VALUES.items() if k not in data}


def config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """Rebuild a config saved by ``to_dict``.

    Unknown keys from other versions are dropped, renamed ones (``RENAMED``: ``encoder_lr`` is
    ``aux_lr``) read under their new name, and a field the saved config predates takes the value
    its version used (``LEGACY_VALUES``: a config without ``encoder_update`` is ``joint``).
    """
    data = {RENAMED.get(k, k): v for k, v in data.items()}
    values = {k: v for k, v in data.items() if k in FIELD_NAMES}
    return TrainConfig(**{**legacy_fields(data), **values})


def config_markdown() -> str:
    """The table of every config field for docs/training.md, grouped as in the dataclass."""
    lines = ["| field | CLI option | type | default | meaning |", "|---|---|---|---|---|"]
    for name, tname, default, group, help_text in field_docs():
        option = "--" + name.replace("_", "-")
        lines.append(f"| `{name}` | `{option}` | {tname} | `{default}` | {help_text} |")
    return "\n".join(lines)
