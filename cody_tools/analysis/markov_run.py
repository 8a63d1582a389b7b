"""`cody markov`: the Markov metrics of several checkpoints on one shared set of observations."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..checkpoints import LoadedEncoder, load_dynamics
from ..envs import get_task
from ..external import checkpoint_name, is_external, load_any_encoder
from ..errors import UsageError
from ..fileio import atomic_write_text
from ..runs import encoder_file
from .coloring import DOMAIN_JOINTS
from .markov import (MIN_INTERVAL_EPISODES, MODELS, Interval, episodes_for, markov_gap_interval,
                     own_model_error_interval, prediction_error_interval, split_episodes, state_probe_intervals)
from .plots import new_figure, save_figure
from ..options import option
from .rollouts import Rollouts, check_policy, collect_shared, describe_policy, encode_rollouts, require_pixels

METRIC_LABELS = {
    "prediction_error": "prediction error (0 best)",
    "markov_gap": "Markov gap (0 = Markov)",
    "r2_qpos": "R^2 qpos (angles as cos, sin)",
    "r2_qvel": "R^2 qvel",
    "own_model_error": "own model error (0 best)",
}


Y_CLIP = 1.5  # the metrics live near [0, 1]; larger values are written on their bars


@dataclass
class MarkovConfig:
    """Options of ``run_markov`` (and `cody markov`)."""

    checkpoints: list[str] = option(..., "encoder.pt files (or run folders); one task or several.", argument=True)
    episodes: int = option(30, f"Episodes to roll out; a third are held out for the metrics (30: 10 held out; "
                           f"fewer than {MIN_INTERVAL_EPISODES} held out print no interval). "
                           "A cartpole episode takes about 5 s on 2 CPU cores, a walker one about 20 s.")
    history: int = option(2, "Past steps the history regressor of the Markov gap sees.")
    model: str = option("ridge", f"Regressor: {', '.join(MODELS)} (ridge: penalty by grouped CV over episodes; "
                        "mlp: early stopping on held-out episodes).")
    policy: str | None = option(None, "What acts in the rollouts: random, trained (the first checkpoint's "
                                "policy.pt), or a policy.pt / run folder. Default: random when several "
                                "checkpoints are compared (no compared encoder drives the actions), the "
                                "checkpoint's own policy when it is alone.")
    seed: int = option(0, "Seed of rollouts, split and bootstrap.")
    out: str | None = option(None, "Output folder (default: <first run folder>/analysis).")
    show_progress: bool = option(True, "Show a progress bar while rolling out.", cli=False)

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        if not self.checkpoints:
            raise UsageError("give at least one checkpoint")
        if self.model not in MODELS:
            raise UsageError(f"unknown model '{self.model}'; choose one of: {', '.join(MODELS)}")
        if self.history < 1:
            raise UsageError(f"history must be at least 1, got {self.history}")
        if self.episodes < 3:
            raise UsageError(f"episodes must be at least 3 (2 to fit on, 1 held out), got {self.episodes}")
        check_policy(self.policy)


@dataclass
class MarkovResult:
    """Per-checkpoint figures (each an Interval) and the written files."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    json_path: Path | None = None
    png_path: Path | None = None
    warnings: list[str] = field(default_factory=list)   # one line each, for the terminal


def _own_model_predictions(path: Path, z: np.ndarray, actions: np.ndarray) -> np.ndarray | None:
    dyn = None if is_external(path) else load_dynamics(path)
    if dyn is None:
        return None
    psi, g = dyn
    with torch.no_grad():
        zt, at = torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(actions, dtype=torch.float32)
        return g(zt, psi(at)).numpy()


def probe_positions(qpos: np.ndarray, task: str) -> np.ndarray:
    """The positions a probe should read: slide joints as they are, each hinge angle as its
    (cos, sin). Pixels show an angle modulo a turn, and a pole that spins (random actions on
    cartpole reach 15 turns) makes the raw angle unreadable by any encoder."""
    joints = DOMAIN_JOINTS.get(get_task(task).domain)
    if joints is None or len(joints) != qpos.shape[1]:
        return qpos
    cols = []
    for i, (_, kind) in enumerate(joints):
        cols += [qpos[:, i]] if kind == "slide" else [np.cos(qpos[:, i]), np.sin(qpos[:, i])]
    return np.stack(cols, axis=1)


def measure(path: Path, enc_meta: dict[str, Any], ro: Rollouts, z: np.ndarray, cfg: MarkovConfig) -> dict[str, Any]:
    """Every metric of one encoder's latents ``z`` of the rollouts (``enc_meta``: its checkpoint's metadata)."""
    probe = state_probe_intervals(z, {"qpos": probe_positions(ro.qpos, enc_meta["task"]), "qvel": ro.qvel},
                                  ro.episodes, seed=cfg.seed)
    metrics: dict[str, Interval | None] = {
        "prediction_error": prediction_error_interval(z, ro.actions, ro.episodes, model=cfg.model, seed=cfg.seed),
        "markov_gap": markov_gap_interval(z, ro.actions, ro.episodes, history=cfg.history, model=cfg.model,
                                          seed=cfg.seed),
        "r2_qpos": probe["qpos"], "r2_qvel": probe["qvel"], "r2_both": probe["both"],
        "own_model_error": None,
    }
    zhat = _own_model_predictions(path, z, ro.actions)
    if zhat is not None:
        metrics["own_model_error"] = own_model_error_interval(z, zhat, ro.episodes, seed=cfg.seed)
    return {"checkpoint": str(path), "task": enc_meta["task"], "method": enc_meta["method"],
            "env_step": enc_meta["env_step"], "latent_dim": enc_meta["latent_dim"],
            "metrics": {k: (v.as_dict() if v is not None else None) for k, v in metrics.items()}}


def _group_by_task(paths: list[Path]) -> dict[str, list[tuple[Path, LoadedEncoder]]]:
    groups: dict[str, list[tuple[Path, LoadedEncoder]]] = {}
    for p in paths:
        enc = load_any_encoder(p)
        require_pixels(enc, p)
        groups.setdefault(enc.meta["task"], []).append((p, enc))
    return groups


def _interval_warning(heldout: int, episodes: int) -> str | None:
    if heldout >= MIN_INTERVAL_EPISODES:
        return None
    return (f"only {heldout} held-out episode{'s' if heldout != 1 else ''} of {episodes}: no intervals "
            f"(estimates only); ask for --episodes {episodes_for(MIN_INTERVAL_EPISODES)} or more for "
            f"{MIN_INTERVAL_EPISODES} held-out episodes, 30 for 10")


def run_markov(cfg: MarkovConfig) -> MarkovResult:
    """Collect rollouts once per task (random actions when several checkpoints are compared, the
    checkpoint's own policy when it is alone, or ``cfg.policy``), encode them with every checkpoint
    of that task, measure, and write markov.json and markov.png.

    Raises:
        UsageError: bad options or a state-sac checkpoint. CheckpointError: unreadable files.
    """
    cfg.validate()
    paths = [encoder_file(c) for c in cfg.checkpoints]
    result = MarkovResult()
    for task, group in _group_by_task(paths).items():
        shared = collect_shared([p for p, _ in group], cfg.policy, episodes=cfg.episodes, seed=cfg.seed,
                                show_progress=cfg.show_progress)
        ro = shared.rollouts
        result.warnings += [shared.warning] if shared.warning else []
        heldout = len(split_episodes(ro.episodes, cfg.seed)[1])
        note = _interval_warning(heldout, cfg.episodes)
        result.warnings += [note] if note and note not in result.warnings else []
        for p, enc in group:
            z = ro.latents if p == shared.source else encode_rollouts(ro, enc)
            row = measure(p, enc.meta, ro, z, cfg)
            row.update(policy=describe_policy(shared.policy), episodes=cfg.episodes, heldout_episodes=heldout,
                       model=cfg.model, history=cfg.history)
            result.rows.append(row)
    out = Path(cfg.out) if cfg.out else paths[0].parent / "analysis"
    result.json_path = atomic_write_text(out / "markov.json", json.dumps(result.rows, indent=2) + "\n")
    result.png_path = markov_png(result.rows, out / "markov.png")
    return result


def _label(row: dict[str, Any]) -> str:
    return f"{checkpoint_name(row['checkpoint'])} ({row['method']})"


def format_value(m: dict[str, Any] | None) -> str:
    """'0.123 [0.100, 0.150]', the estimate alone where there is no interval, 'n/a' for no figure."""
    if m is None:
        return "n/a"
    if m["low"] is None:
        return f"{m['value']:.3f}"
    return f"{m['value']:.3f} [{m['low']:.3f}, {m['high']:.3f}]"


TABLE_KEYS = ["prediction_error", "markov_gap", "r2_qpos", "r2_qvel", "own_model_error"]


def format_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table: one row per checkpoint, each figure with its 95% interval and, beside them,
    the number of held-out episodes the intervals are over."""
    head = ("| checkpoint | task | method | step | held-out episodes | "
            + " | ".join(METRIC_LABELS[k] for k in TABLE_KEYS) + " |")
    lines = [head, "|" + "---|" * (5 + len(TABLE_KEYS))]
    for r in rows:
        cells = [format_value(r["metrics"][k]) for k in TABLE_KEYS]
        lines.append(f"| {checkpoint_name(r['checkpoint'])} | {r['task']} | {r['method']} | {r['env_step']} | "
                     f"{r['heldout_episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def error_bar(m: dict[str, Any] | None) -> tuple[float, float]:
    """Lengths below and above the estimate of its interval, clipped at 0 (a percentile interval
    need not contain the estimate); (0, 0) without an interval."""
    if m is None or m["low"] is None:
        return 0.0, 0.0
    return max(0.0, m["value"] - m["low"]), max(0.0, m["high"] - m["value"])


def markov_png(rows: list[dict[str, Any]], path: Path) -> Path:
    """Grouped bars (one group per metric, one bar per checkpoint) with 95% intervals."""
    keys = list(METRIC_LABELS)
    fig = new_figure(10, 4.5)
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(rows))
    for i, r in enumerate(rows):
        vals, lo, hi = [], [], []
        for k in keys:
            m = r["metrics"][k]
            v = np.nan if m is None else m["value"]
            below, above = error_bar(m) if m is not None and abs(v) <= Y_CLIP else (0.0, 0.0)
            vals.append(v)
            lo.append(below)
            hi.append(above)
        x = np.arange(len(keys)) + (i - (len(rows) - 1) / 2) * width
        ax.bar(x, np.clip(vals, -Y_CLIP, Y_CLIP), width, yerr=[lo, hi], capsize=3, label=_label(r))
        for xi, v in zip(x, vals):
            if np.isfinite(v) and abs(v) > Y_CLIP:  # off the scale: print the value on the bar
                ax.text(xi, np.sign(v) * Y_CLIP, f"{v:.3g}", ha="center", va="bottom", fontsize=7)
    ax.set_ylim(-0.2, Y_CLIP * 1.08)
    ax.set_xticks(np.arange(len(keys)), [METRIC_LABELS[k] for k in keys], fontsize=8)
    ax.axhline(0, color="black", linewidth=0.5)
    heldout = sorted({r.get("heldout_episodes", 0) for r in rows})
    bars = "95% intervals" if heldout[0] >= MIN_INTERVAL_EPISODES else "no intervals below 5 held-out episodes"
    ax.set_title(f"Markov metrics on {'/'.join(map(str, heldout))} held-out episodes "
                 f"({rows[0]['model']} regressors, {bars})", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
