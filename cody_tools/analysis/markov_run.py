"""`cody markov`: the Markov metrics of several checkpoints on one shared set of observations."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..checkpoints import LoadedEncoder, load_dynamics, load_encoder
from ..errors import UsageError
from ..fileio import atomic_write_text
from ..runs import encoder_file
from .markov import (MODELS, Interval, markov_gap_interval, own_model_error_interval,
                     prediction_error_interval, state_probe_intervals)
from .plots import new_figure, save_figure
from ..options import option
from .rollouts import POLICIES, Rollouts, collect, encode_rollouts, require_pixels

METRIC_LABELS = {
    "prediction_error": "prediction error (0 best)",
    "markov_gap": "Markov gap (0 = Markov)",
    "r2_qpos": "R^2 qpos",
    "r2_qvel": "R^2 qvel",
    "own_model_error": "own model error (0 best)",
}


Y_CLIP = 1.5  # the metrics live near [0, 1]; larger values are written on their bars


@dataclass
class MarkovConfig:
    """Options of ``run_markov`` (and `cody markov`)."""

    checkpoints: list[str] = option(..., "encoder.pt files (or run folders); one task or several.", argument=True)
    episodes: int = option(10, "Episodes to roll out; 30% are held out for the metrics.")
    history: int = option(2, "Past steps the history regressor of the Markov gap sees.")
    model: str = option("ridge", f"Regressor: {', '.join(MODELS)} (ridge: penalty by leave-one-out).")
    policy: str | None = option(None, f"{' or '.join(POLICIES)} (default: trained when the first checkpoint has policy.pt).")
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
        if self.episodes < 2:
            raise UsageError(f"episodes must be at least 2 (some are held out), got {self.episodes}")
        if self.policy is not None and self.policy not in POLICIES:
            raise UsageError(f"unknown policy '{self.policy}'; choose {' or '.join(POLICIES)}")


@dataclass
class MarkovResult:
    """Per-checkpoint figures (each an Interval) and the written files."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    json_path: Path | None = None
    png_path: Path | None = None


def _own_model_predictions(path: Path, z: np.ndarray, actions: np.ndarray) -> np.ndarray | None:
    dyn = load_dynamics(path)
    if dyn is None:
        return None
    psi, g = dyn
    with torch.no_grad():
        zt, at = torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(actions, dtype=torch.float32)
        return g(zt, psi(at)).numpy()


def measure(path: Path, enc_meta: dict[str, Any], ro: Rollouts, z: np.ndarray, cfg: MarkovConfig) -> dict[str, Any]:
    """Every metric of one encoder's latents ``z`` of the rollouts (``enc_meta``: its checkpoint's metadata)."""
    probe = state_probe_intervals(z, {"qpos": ro.qpos, "qvel": ro.qvel}, ro.episodes, seed=cfg.seed)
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
        enc = load_encoder(p)
        require_pixels(enc, p)
        groups.setdefault(enc.meta["task"], []).append((p, enc))
    return groups


def run_markov(cfg: MarkovConfig) -> MarkovResult:
    """Collect rollouts once per task (with the first checkpoint's policy), encode them with
    every checkpoint of that task, measure, and write markov.json and markov.png.

    Raises:
        UsageError: bad options or a state-sac checkpoint. CheckpointError: unreadable files.
    """
    cfg.validate()
    paths = [encoder_file(c) for c in cfg.checkpoints]
    result = MarkovResult()
    for task, group in _group_by_task(paths).items():
        first = group[0][0]
        ro = collect(first, episodes=cfg.episodes, policy=cfg.policy, seed=cfg.seed,
                     show_progress=cfg.show_progress)
        for p, enc in group:
            z = ro.latents if p == first else encode_rollouts(ro, enc)
            row = measure(p, enc.meta, ro, z, cfg)
            row.update(policy_from=str(first), episodes=cfg.episodes, model=cfg.model, history=cfg.history)
            result.rows.append(row)
    out = Path(cfg.out) if cfg.out else paths[0].parent / "analysis"
    result.json_path = atomic_write_text(out / "markov.json", json.dumps(result.rows, indent=2) + "\n")
    result.png_path = markov_png(result.rows, out / "markov.png")
    return result


def _label(row: dict[str, Any]) -> str:
    return f"{Path(row['checkpoint']).parent.name} ({row['method']})"


def format_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table: one row per checkpoint, each figure with its 95% interval."""
    keys = ["prediction_error", "markov_gap", "r2_qpos", "r2_qvel", "own_model_error"]
    head = "| checkpoint | task | method | step | " + " | ".join(METRIC_LABELS[k] for k in keys) + " |"
    lines = [head, "|" + "---|" * (4 + len(keys))]
    for r in rows:
        cells = []
        for k in keys:
            m = r["metrics"][k]
            cells.append("n/a" if m is None else f"{m['value']:.3f} [{m['low']:.3f}, {m['high']:.3f}]")
        lines.append(f"| {Path(r['checkpoint']).parent.name} | {r['task']} | {r['method']} | {r['env_step']} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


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
            shown = m is not None and abs(v) <= Y_CLIP
            vals.append(v)
            lo.append(v - m["low"] if shown else 0)
            hi.append(m["high"] - v if shown else 0)
        x = np.arange(len(keys)) + (i - (len(rows) - 1) / 2) * width
        ax.bar(x, np.clip(vals, -Y_CLIP, Y_CLIP), width, yerr=[lo, hi], capsize=3, label=_label(r))
        for xi, v in zip(x, vals):
            if np.isfinite(v) and abs(v) > Y_CLIP:  # off the scale: print the value on the bar
                ax.text(xi, np.sign(v) * Y_CLIP, f"{v:.3g}", ha="center", va="bottom", fontsize=7)
    ax.set_ylim(-0.2, Y_CLIP * 1.08)
    ax.set_xticks(np.arange(len(keys)), [METRIC_LABELS[k] for k in keys], fontsize=8)
    ax.axhline(0, color="black", linewidth=0.5)
    ax.set_title(f"Markov metrics on held-out episodes ({rows[0]['model']} regressors, 95% intervals)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
