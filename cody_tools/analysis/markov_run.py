"""`cody markov`: the Markov measures of several checkpoints on one shared set of observations."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..encoders import EncoderSource, open_encoder, resolve_sources
from ..envs import get_task
from ..errors import UsageError
from ..fileio import atomic_write_text
from ..progress import StepProgress
from ..palette import REFERENCE_COLOR, method_color
from ..runs import analysis_dir, encoder_file
from .coloring import domain_joints
from .markov import ACTIONS_ONLY, HISTORIES, MAX_LATENT_DIMS, ORACLE, MarkovData, Measures, measure
from .markov_config import PAIRS, MarkovConfig, parse_histories  # noqa: F401 (the options; re-exported)
from .plots import new_figure, save_figure
from .resample import FOLDS, MIN_INTERVAL_EPISODES, Interval, trimmed_count
from .rollouts import Rollouts, collect_shared, describe_policy, encode_rollouts, require_pixels

REFERENCES = (ORACLE, ACTIONS_ONLY)


def metric_labels(histories: tuple[int, ...]) -> dict[str, str]:
    """Column key -> label, in table order, for these history lengths (the self-prediction
    columns use the longest)."""
    h = histories[-1]
    labels = {"next_state_error": "next-state error (0 best)",
              "explained": "explained beyond actions (0 = holds nothing)"}
    labels.update({f"history_gain_h{k}": f"history gain h={k} (0 = Markov)" for k in histories})
    labels.update({"self_error": "self-prediction error (0 best)",
                   f"self_cmi_h{h}": f"self CMI h={h}, nats (0 = Markov)",
                   f"self_ratio_h{h}": f"self error ratio h={h} (diluted by noise dims)",
                   "r2_qpos": "R^2 qpos (angles as cos, sin)", "r2_qvel": "R^2 qvel",
                   "own_model_error": "own model error (0 best)"})
    return labels


@dataclass
class MarkovResult:
    """Per-checkpoint figures (each an Interval as a dict), paired differences and the written files."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    paired: list[dict[str, Any]] = field(default_factory=list)
    json_path: Path | None = None
    png_path: Path | None = None
    warnings: list[str] = field(default_factory=list)   # one line each, for the terminal


def _own_model_predictions(enc: EncoderSource, z: np.ndarray, actions: np.ndarray) -> np.ndarray | None:
    dyn = enc.dynamics()
    if dyn is None:
        return None
    psi, g = dyn
    with torch.no_grad():
        zt, at = torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(actions, dtype=torch.float32)
        return g(zt, psi(at)).numpy()


def _joints(task: str, nq: int) -> tuple[tuple[str, str], ...]:
    domain = get_task(task).domain
    joints = domain_joints(domain)  # the domain's table, or its MuJoCo model's joint types
    if len(joints) != nq:
        raise UsageError(f"task {task}: its state features are unknown for {nq} positions (the domain "
                         f"'{domain}' has {len(joints)} joints)")
    return joints


def probe_positions(qpos: np.ndarray, task: str) -> np.ndarray:
    """The positions a probe should read: slide joints as they are, each hinge angle as its
    (cos, sin). Pixels show an angle modulo a turn, and a pole that spins (random actions on
    cartpole reach 15 turns) makes the raw angle unreadable by any encoder.

    Raises:
        UsageError: a task whose model has a free or ball joint (no per-joint angle to read).
    """
    cols = []
    for i, (_, kind) in enumerate(_joints(task, qpos.shape[1])):
        cols += [qpos[:, i]] if kind == "slide" else [np.cos(qpos[:, i]), np.sin(qpos[:, i])]
    return np.stack(cols, axis=1)


def markov_data(ro: Rollouts, task: str) -> MarkovData:
    """The rows every encoder of ``task`` is measured on: actions, episodes, the state as the
    pixels show it (positions, then velocities) and the rewards."""
    positions = probe_positions(ro.qpos, task)
    return MarkovData(actions=ro.actions, episodes=ro.episodes, state=np.concatenate([positions, ro.qvel], axis=1),
                      reward=ro.rewards, position_dims=positions.shape[1])


def _group_by_task(paths: list[Path]) -> dict[str, list[tuple[Path, EncoderSource]]]:
    groups: dict[str, list[tuple[Path, EncoderSource]]] = {}
    for p in paths:
        enc = open_encoder(p)
        require_pixels(enc, p)
        groups.setdefault(enc.task, []).append((p, enc))
    return groups


def _interval_warning(episodes: int) -> str | None:
    if episodes >= MIN_INTERVAL_EPISODES:
        return None
    return (f"only {episodes} episode{'s' if episodes != 1 else ''}: no intervals (estimates only); below "
            f"{MIN_INTERVAL_EPISODES} episodes a 95% interval over episodes covers less than 93% of the time on "
            f"the values measured in docs/metrics.md; ask for --episodes {MIN_INTERVAL_EPISODES} or more")


def interval_note(trim: float, episodes: int) -> str:
    """One line on what the figures and their intervals are, for the tables' reader."""
    if trim > 0:
        k = trimmed_count(episodes, trim)
        mean = (f"next-state error, explained and history gains are {100 * trim:g}%-trimmed means over episodes "
                f"({k} of {episodes} dropped at each end), with Tukey-McLaughlin intervals; the other figures: ")
    else:
        mean = "every figure: "
    return f"intervals: 95%; {mean}+- t x the jackknife standard error over episodes (docs/metrics.md, Intervals)"


def _measure_task(group: list[tuple[Path, EncoderSource]], cfg: MarkovConfig, result: MarkovResult) -> None:
    """Roll out once for a task's encoders, measure them all on those rows, add rows and pairs."""
    paths = [p for p, _ in group]
    shared = collect_shared(paths, cfg.policy, episodes=cfg.episodes, seed=cfg.seed,
                            show_progress=cfg.show_progress, workers=cfg.workers, sources=[e for _, e in group])
    ro, task = shared.rollouts, group[0][1].task
    result.warnings += [shared.warning] if shared.warning else []
    heldout = len(np.unique(ro.episodes))   # cross-fitted: every episode is held out once
    note = _interval_warning(heldout)
    result.warnings += [note] if note and note not in result.warnings else []
    names = {p: _unique_name(p, enc, group) for p, enc in group}
    latents, own = {}, {}
    for p, enc in group:
        latents[names[p]] = ro.latents if p == shared.source else encode_rollouts(ro, enc)
        own[names[p]] = _own_model_predictions(enc, latents[names[p]], ro.actions)
    # the bar's size until measure's first report says it (splits x folds x latents, references included)
    guess = cfg.splits * FOLDS * (len(group) + len(REFERENCES))
    with StepProgress(guess, description=f"{cfg.model} fits (latent x fold)", enabled=cfg.show_progress,
                      training=False) as bar:
        m = measure(latents, markov_data(ro, task), own=own, histories=cfg.history, model=cfg.model,
                    seed=cfg.seed, splits=cfg.splits, all_pairs=cfg.pairs == "all", trim=cfg.trim,
                    progress=lambda done, total: bar.update(done, total=total))
    common = dict(task=task, policy=describe_policy(shared.policy), episodes=cfg.episodes, heldout_episodes=heldout,
                  model=cfg.model, histories=list(m.histories), splits=cfg.splits, trim=cfg.trim)
    for p, enc in group:
        meta = enc.meta
        result.rows.append({"name": names[p], "checkpoint": str(p), "digest": enc.digest, "method": meta["method"],
                            "env_step": meta["env_step"], "latent_dim": meta["latent_dim"], **common,
                            "latent_pca": _pca_record(m, names[p]), "metrics": _as_dicts(m.rows[names[p]])})
    for ref in REFERENCES:
        result.rows.append({"name": ref, "checkpoint": None, "digest": None, "method": "reference", "env_step": None,
                            "latent_dim": None, **common, "latent_pca": None, "metrics": _as_dicts(m.rows[ref])})
    for (a, b), figures in m.paired.items():
        result.paired.append({"a": a, "b": b, **common, "metrics": _as_dicts(figures)})
    result.warnings += _holds_nothing(m, list(names.values())) + _reduced_notes(m)


def _pca_record(m: Measures, name: str) -> dict[str, Any] | None:
    """markov.json's account of a latent measured as its principal components (None: whole)."""
    red = m.reduced.get(name)
    if red is None:
        return None
    return {"latent_dim": red.dims, "components": red.components, "fitted_on": "each fold's training episodes",
            "explained_variance": [round(v, 4) for v in red.explained], "own_model_error": "on the whole latent"}


def _reduced_notes(m: Measures) -> list[str]:
    """A line for each latent that was measured as its leading principal components."""
    return [f"{name}: its {red.dims}-d latent is measured as its {red.components} leading principal components "
            f"(PCA fitted on each fold's training episodes only, keeping {100 * min(red.explained):.0f}% of "
            f"their variance; more than {MAX_LATENT_DIMS} dimensions cost too much time for the "
            "regressors); the own-model error uses the whole latent" for name, red in m.reduced.items()]


def _unique_name(path: Path, enc: EncoderSource, group: list[tuple[Path, EncoderSource]]) -> str:
    """The checkpoint's table name, with its path when two compared checkpoints share it."""
    return enc.name if [e.name for _, e in group].count(enc.name) == 1 else str(path)


def _as_dicts(figures: dict[str, Interval]) -> dict[str, dict[str, Any]]:
    return {k: v.as_dict() for k, v in figures.items()}


def _holds_nothing(m: Measures, names: list[str]) -> list[str]:
    """A line for each encoder whose latent explains no more of the next state than the actions."""
    out = []
    for name in names:
        ex = m.rows[name]["explained"]
        if ex.value < 0.02 or (ex.low is not None and ex.low <= 0):
            out.append(f"{name}: its latent explains no more of the next state than the actions alone "
                       f"({ex.value:+.3f}): it holds (almost) nothing, so small gains mean nothing about "
                       "Markovianity")
    return out


def run_markov(cfg: MarkovConfig) -> MarkovResult:
    """Collect rollouts once per task (random actions when several checkpoints are compared, the
    checkpoint's own policy when it is alone, or ``cfg.policy``), encode them with every checkpoint
    of that task, measure them on the same rows and folds, and write markov.json and markov.png.

    Raises:
        UsageError: bad options, a state-sac checkpoint, a history too long for the episodes or
            a task whose state features are unknown. CheckpointError: unreadable files.
    """
    cfg.validate()
    cfg = resolve_sources(cfg, "checkpoints")
    paths = [encoder_file(c) for c in cfg.checkpoints]
    result = MarkovResult()
    for group in _group_by_task(paths).values():
        _measure_task(group, cfg, result)
    out = Path(cfg.out) if cfg.out else analysis_dir(paths[0])
    doc = {"rows": result.rows, "paired": result.paired}
    result.json_path = atomic_write_text(out / "markov.json", json.dumps(doc, indent=2) + "\n")
    result.png_path = markov_png(result.rows, out / "markov.png")
    return result


def format_value(m: dict[str, Any] | None, signed: bool = False) -> str:
    """'0.123 [0.100, 0.150]', then ' sd 0.010' (the spread over splits) with several splits;
    the estimate alone where there is no interval; 'n/a' for no figure."""
    if m is None:
        return "n/a"
    fmt = "{:+.3f}" if signed else "{:.3f}"
    text = fmt.format(m["value"])
    if m["low"] is not None:
        text += f" [{fmt.format(m['low'])}, {fmt.format(m['high'])}]"
    if m.get("split_sd") is not None:
        text += f" sd {m['split_sd']:.3f}"
    return text


def _histories(rows: list[dict[str, Any]]) -> tuple[int, ...]:
    return tuple(rows[0].get("histories", HISTORIES)) if rows else HISTORIES


def format_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table: one row per checkpoint and reference, its latent's width (and the PCA it
    was measured through, if any), each figure with its 95% interval and, beside them, the
    number of episodes the intervals are over (each held out once)."""
    labels = metric_labels(_histories(rows))
    head = "| checkpoint | task | method | step | latent | episodes | " + " | ".join(labels.values()) + " |"
    lines = [head, "|" + "---|" * (6 + len(labels))]
    for r in rows:
        cells = [format_value(r["metrics"].get(k)) for k in labels]
        step = "" if r["env_step"] is None else r["env_step"]
        lines.append(f"| {r['name']} | {r['task']} | {r['method']} | {step} | {_latent_cell(r)} | "
                     f"{_episodes_cell(r)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _episodes_cell(row: dict[str, Any]) -> str:
    """'50', or '4 (no intervals below 20)' where the episodes are too few for an interval."""
    n = row["heldout_episodes"]
    return str(n) if n >= MIN_INTERVAL_EPISODES else f"{n} (no intervals below {MIN_INTERVAL_EPISODES})"


def _latent_cell(row: dict[str, Any]) -> str:
    """'50', or '1024 -> PCA 256' for a latent measured as its principal components; '' for a reference."""
    pca = row.get("latent_pca")
    if pca:
        return f"{pca['latent_dim']} -> PCA {pca['components']}"
    return "" if row.get("latent_dim") is None else str(row["latent_dim"])


def _verdict(m: dict[str, Any]) -> str:
    if m["low"] is None:
        return "(no interval)"
    return "separate" if m["low"] > 0 or m["high"] < 0 else "not separated"


def format_paired(paired: list[dict[str, Any]], rows: list[dict[str, Any]]) -> str:
    """Markdown table of each figure's paired difference A - B (the first checkpoint minus each
    other one, or every pair), its 95% paired interval over the same episodes,
    and a verdict."""
    if not paired:
        return ""
    labels = metric_labels(_histories(rows))
    head = "| A - B | episodes | " + " | ".join(labels.values()) + " |"
    lines = [head, "|" + "---|" * (2 + len(labels))]
    for p in paired:
        cells = [("n/a" if k not in p["metrics"] else
                  f"{format_value(p['metrics'][k], signed=True)} {_verdict(p['metrics'][k])}") for k in labels]
        lines.append(f"| {p['a']} - {p['b']} | {_episodes_cell(p)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def error_bar(m: dict[str, Any] | None) -> tuple[float, float]:
    """Lengths below and above the estimate of its interval, clipped at 0; (0, 0) without an interval."""
    if m is None or m["low"] is None:
        return 0.0, 0.0
    return max(0.0, m["value"] - m["low"]), max(0.0, m["high"] - m["value"])


def _panel_keys(rows: list[dict[str, Any]]) -> list[str]:
    h = _histories(rows)[-1]
    return ["next_state_error", "explained", f"history_gain_h{h}", f"self_cmi_h{h}", f"self_ratio_h{h}",
            "r2_qpos", "r2_qvel", "own_model_error"]


def markov_png(rows: list[dict[str, Any]], path: Path) -> Path:
    """One panel per figure: a bar per checkpoint (its method's colour) with its 95% interval,
    the references (oracle, actions only) as lines where they have the figure."""
    keys, labels = _panel_keys(rows), metric_labels(_histories(rows))
    encoders = [r for r in rows if r["method"] != "reference"]
    fig = new_figure(3.2 * 4, 3.0 * 2)
    for i, key in enumerate(keys):
        ax = fig.add_subplot(2, 4, i + 1)
        for j, r in enumerate(encoders):
            m = r["metrics"].get(key)
            if m is None:
                continue
            below, above = error_bar(m)
            repeat = [e["method"] for e in encoders[:j]].count(r["method"])  # a second checkpoint of a method
            ax.bar(j, m["value"], 0.7, yerr=[[below], [above]], capsize=3, color=method_color(r["method"], j),
                   hatch=("", "//", "..", "xx")[repeat % 4], edgecolor="white", label=r["name"])
        for r, style in zip([r for r in rows if r["method"] == "reference"], ("--", ":")):
            if key in r["metrics"]:
                ax.axhline(r["metrics"][key]["value"], color=REFERENCE_COLOR, linestyle=style, linewidth=1,
                           label=r["name"])
        ax.axhline(0, color="black", linewidth=0.5)
        ax.set_xticks([])
        ax.set_title(labels[key], fontsize=8)
    handles, names = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(6, len(names)), fontsize=8)
    heldout = sorted({r.get("heldout_episodes", 0) for r in rows})
    trim = rows[0].get("trim", 0.0)
    bars = ("95% intervals over episodes" if heldout[0] >= MIN_INTERVAL_EPISODES
            else f"no intervals below {MIN_INTERVAL_EPISODES} episodes") + (f"; means {100 * trim:g}%-trimmed" if trim else "")
    splits = rows[0].get("splits", 1)
    fig.suptitle(f"Markov measures on {'/'.join(map(str, heldout))} episodes, each held out once, {splits} "
                 f"partition{'s' if splits != 1 else ''} into 3 folds ({rows[0]['model']} regressors, {bars})",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    return save_figure(fig, path)
