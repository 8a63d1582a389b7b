"""`cody report`: tables, curves and compute figures from every run folder under a root."""

from __future__ import annotations

import csv
import io
import json
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import UsageError
from .analysis.conjecture import Transfer
from .analysis.plots import mean_band, new_figure, save_figure
from .analysis.rl_stats import Estimate, iqm, last_mean, probability_of_improvement
from .fileio import atomic_write_text
from . import runs as run_files
from .config import PRESETS, legacy_fields, preset_of
from .method_table import METHODS, trained_as
from .paper import PAPER_COMPUTE, paper_value
from .palette import method_color
from .report_config import ReportConfig, parse_steps  # noqa: F401 (the options; re-exported)
from .report_sources import (SHIPPED_ROOT, base_label, encoder_digest, encoder_name,  # noqa: F401 (re-exported)
                             markov_digest, palette_method, run_mode, source_text, step_label,
                             transfer_source)

SEED_LINES_BELOW = 5   # curves: fewer seeds than this draw each seed, not a t band
PAPER_RANGE = (0, 1000)
LINE_STYLES = {"scratch": "-", "frozen": "--", "finetuned": "-."}
# markers that tell apart arms of one colour and line style (one method in several settings)
VARIANT_MARKERS = ("o", "s", "^", "D", "v", "P")
LEGEND_LINE_IN = 0.17  # curves: inches of figure height per legend entry (the legend sits below the axes)


@dataclass
class Run:
    """One run folder: its task, method label, seed, evaluations and compute."""

    path: Path
    task: str
    method: str
    seed: int
    evals: list[tuple[int, float]]          # (env step, mean return)
    seconds_per_1k: float | None = None
    device: str = "unknown"
    signature: dict[str, str] = field(default_factory=dict)   # settings that split a label's runs
    source: str = "none"        # what the arm was given before the target task
    color_method: str = ""      # the method whose palette colour the curve takes
    mode: str = "scratch"       # scratch, frozen or finetuned: the curve's line style
    encoder: str = ""           # a transfer's source encoder (``encoder_name``)
    eval_every: int = 1         # env steps between its evaluations
    budget: int | None = None   # its config's steps


@dataclass
class Cell:
    """One (task, method, step) entry of the table."""

    mean: float | None
    se: float | None
    n: int
    wanted: int
    missing: list[str] = field(default_factory=list)   # run folders without an eval at or before the step
    values: list[float] = field(default_factory=list)  # each seed's return at the step
    iqm: Estimate | None = None
    last3: float | None = None                         # mean over seeds of each seed's last 3 evaluations
    source: str = "none"


def _method_label(cfg: dict, path: Path) -> str:
    # a transfer run trains pixel-sac heads on a loaded encoder: named by its source, not its folder
    if cfg.get("encoder_init"):
        method, task = transfer_source(cfg, path)
        return f"transfer[{run_mode(cfg)} {method} from {task}]" if task else f"transfer[{run_mode(cfg)} {method}]"
    method = trained_as(cfg)
    if run_files.transfer_arm_of(path) == "baseline":
        return f"{method} (transfer baseline)"
    return method


OUTPUT_ONLY = frozenset({"seed", "progress", "tensorboard", "video_every", "device"})
# the budget changes nothing before it is reached (a run extended with --resume --steps rewrites
# it): seeds of one arm may differ in it and still pool, and the row's source says so
BUDGET_FIELDS = frozenset({"steps"})
PRESET_FIELDS = frozenset(k for values in PRESETS.values() for k in values) - {"steps"}
# fields read only by auxiliary objectives and their dynamics model: no setting of a method
# without objectives (pixel-sac, rad, state-sac, a frozen transfer's heads)
AUX_FIELDS = frozenset({"aux_lr", "encoder_update", "action_embed_dim", "action_hidden_dim",
                        "transition_hidden_dim", "dynamics_layernorm", "transition_tau",
                        "mvmi_weight", "tmi_weight", "pred_weight", "curl_weight"})


def pooled_config(cfg: dict) -> dict[str, str]:
    """What must be equal for two runs to be seeds of one arm: every config field (a field the
    config predates at its legacy value) except ``OUTPUT_ONLY``, ``BUDGET_FIELDS`` and the fields
    only objectives it does not train read (``AUX_FIELDS`` too for a run that trains none);
    values as JSON, and the encoder a transfer loaded by ``encoder_name`` (one encoder, copied
    to two machines, is one source; two external encoders in one folder are two)."""
    full = {**legacy_fields(cfg), **cfg}
    if "encoder_lr" in full and "aux_lr" not in full:   # the old name of aux_lr
        full["aux_lr"] = full.pop("encoder_lr")
    method = METHODS.get(full.get("method", ""))
    trains_aux = method is None or bool(method.objectives)
    if full.get("encoder_init") and full.get("freeze_encoder", True):
        trains_aux = False   # frozen: only the new heads learn
    unread = frozenset() if method is None else _unread_objective_fields(method.objectives if trains_aux else ())
    skip = OUTPUT_ONLY | BUDGET_FIELDS | unread
    out = {k: json.dumps(v, sort_keys=True) for k, v in full.items() if k not in skip}
    if out.pop("encoder_init", None) is not None and full["encoder_init"]:
        out["encoder"] = encoder_name(full["encoder_init"])
    return out


def _unread_objective_fields(trained: Sequence[str]) -> frozenset[str]:
    """Config fields read only by auxiliary objectives other than ``trained`` (none trained: also
    ``AUX_FIELDS``, as for pixel-sac or a frozen transfer's heads): no value of them changes the
    run, and a config written before such an objective existed lacks them (the decoder's fields
    in a CoDy config of before sac-ae)."""
    from .losses import OBJECTIVES

    read = {f for name in trained for f in OBJECTIVES[name].named_fields()}
    unread = {f for name, o in OBJECTIVES.items() if name not in trained for f in o.named_fields()}
    return frozenset(unread - read) | (frozenset() if trained else AUX_FIELDS)


def config_differences(configs: list[dict]) -> list[str]:
    """The ``pooled_config`` fields in which the given configs differ (missing counts as a value)."""
    views = [pooled_config(c) for c in configs]
    keys = sorted({k for v in views for k in v})
    return [k for k in keys if len({v.get(k, "-") for v in views}) > 1]


def _signature(cfg: dict) -> dict[str, str]:
    """The settings beside the method label that make two runs different experiments: the preset
    by name, and every other ``pooled_config`` field on its own."""
    sig = {"preset": preset_of(cfg)}
    sig.update({k: v for k, v in pooled_config(cfg).items() if k not in PRESET_FIELDS | {"method", "task"}})
    return sig


def name_differences(runs: list[Run]) -> None:
    """Runs of one (task, label) that differ in a signature setting never pool: each gets the
    settings that differ added to its label, e.g. ``cody [preset=cpu]``."""
    groups: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        groups[(r.task, r.method)].append(r)
    for group in groups.values():
        keys = sorted({k for r in group for k in r.signature})
        differ = [k for k in keys if len({r.signature.get(k, "-") for r in group}) > 1]
        for r in group if differ else ():
            r.method += " [" + ", ".join(f"{k}={r.signature.get(k, '-')}" for k in differ) + "]"


def find_runs(root: Path) -> list[Run]:
    """Every folder under ``root`` that holds config.json and eval.csv, labelled so that one label
    is one experiment: the method it really trained (``trained_as``), a transfer's source and
    mode, and any preset or auxiliary learning rate in which runs of that label differ."""
    runs = []
    for evals in sorted(Path(root).rglob(run_files.EVAL_CSV)):
        folder = evals.parent
        if not (folder / run_files.CONFIG).is_file():
            continue
        cfg = run_files.read_json(folder)
        if "task" not in cfg or "method" not in cfg:
            continue
        info = folder / run_files.RUN_INFO
        device = run_files.read_json(folder, run_files.RUN_INFO).get("device_name", "unknown") \
            if info.is_file() else "unknown"
        rows = [(r["step"], r["return_mean"]) for r in run_files.read_eval(folder)]
        runs.append(Run(folder, cfg["task"], _method_label(cfg, folder), int(cfg.get("seed", 0)),
                        rows, run_files.seconds_per_1k(folder), device, _signature(cfg),
                        source_text(cfg, folder), palette_method(cfg, folder), run_mode(cfg),
                        pooled_config(cfg).get("encoder", ""), eval_interval(cfg, rows),
                        cfg["steps"] if isinstance(cfg.get("steps"), int) else None))
    name_differences(runs)
    return runs


def value_at(evals: list[tuple[int, float]], step: int) -> float | None:
    """The return of the last evaluation at or before ``step`` (None if there is none)."""
    before = [v for s, v in evals if s <= step]
    return before[-1] if before else None


def eval_interval(cfg: dict, evals: list[tuple[int, float]]) -> int:
    """Env steps between a run's evaluations: its config's ``eval_every``, else the median gap
    between its evaluations (1 with fewer than two)."""
    if isinstance(cfg.get("eval_every"), int) and cfg["eval_every"] > 0:
        return cfg["eval_every"]
    gaps = np.diff([s for s, _ in evals])
    return max(1, int(np.median(gaps))) if len(gaps) else 1


def reached(evals: list[tuple[int, float]], step: int, interval: int = 1) -> bool:
    """Whether the run reached ``step``: it evaluated there, or less than one evaluation
    ``interval`` before it (a step between two of its evaluations)."""
    return any(step - interval < s <= step for s, _ in evals)


def _groups(runs: list[Run]) -> dict[tuple[str, str], list[Run]]:
    groups: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        groups[(r.task, r.method)].append(r)
    return dict(sorted(groups.items()))


def _cell(group: list[Run], step: int) -> Cell:
    """Statistics over the seeds of one label that reached the step (``reached``); the others
    are its ``missing``."""
    there = [reached(r.evals, step, r.eval_every) for r in group]
    counted = [r for r, ok in zip(group, there) if ok]
    vals = [value_at(r.evals, step) for r in counted]
    last3 = [last_mean(r.evals, step) for r in counted]
    mean = float(np.mean(vals)) if vals else None
    se = float(np.std(vals, ddof=1) / math.sqrt(len(vals))) if len(vals) > 1 else None  # one seed: no error
    missing = [str(r.path) for r, ok in zip(group, there) if not ok]
    return Cell(mean, se, len(vals), len(group), missing, vals, iqm(vals) if vals else None,
                float(np.mean(last3)) if last3 else None,
                pooled_source([r.source for r in group], [r.budget for r in group]))


def pooled_source(sources: list[str], budgets: Sequence[int | None] = ()) -> str:
    """One arm's source column: its seeds' source texts, each once, and the step budgets pooled
    where its seeds have several, e.g. "none; budgets 100K and 200K pooled"."""
    text = "; ".join(sorted(set(sources)))
    distinct = [step_label(b) for b in sorted({b for b in budgets if b is not None})]
    if len(distinct) < 2:
        return text
    return f"{text}; budgets {', '.join(distinct[:-1])} and {distinct[-1]} pooled"


def table(runs: list[Run], steps: list[int]) -> dict[tuple[str, str], dict[int, Cell]]:
    """Mean, standard error, IQM and last-three mean over seeds of the return at each step, per (task, method)."""
    return {key: {step: _cell(group, step) for step in steps} for key, group in _groups(runs).items()}


def _fmt(cell: Cell) -> str:
    if cell.mean is None:
        return "missing"
    mark = " *" if cell.missing else ""
    spread = f" +- {cell.se:.0f}" if cell.se is not None else ""
    return f"{cell.mean:.0f}{spread}{mark}"


def _fmt_estimate(est: Estimate | None, digits: int = 0) -> str:
    if est is None:
        return "missing"
    if est.low is None:
        return f"{est.value:.{digits}f} (one seed: no interval)"
    return f"{est.value:.{digits}f} [{est.low:.{digits}f}, {est.high:.{digits}f}]"


def _n_of(n: int, wanted: int) -> str:
    return str(n) if n == wanted else f"{n} of {wanted}"


def _fmt_n(cell: Cell) -> str:
    return _n_of(cell.n, cell.wanted)


TABLE_NOTES = (
    "n: seeds that reached the step (an evaluation at it, or less than one evaluation interval "
    "before it), \"k of m\" where some of the arm's m seeds have not; every column counts only "
    "these seeds. mean +- se: mean and standard error over seeds of each seed's last evaluation "
    "at or before the step. IQM: interquartile mean over seeds "
    "(rliable's 25% trimmed mean: it drops a quarter of the seeds at each end, none below 4 seeds, "
    "where it is the mean) with a 95% stratified bootstrap interval; with 2-3 seeds that interval "
    "cannot reach past the lowest and highest seed and is no more than a rough range. last 3: per "
    "seed, the mean of its last three evaluations at or before the step, then the mean over seeds. "
    "source: what the arm was given before the target task (none: from scratch).")
PAIR_NOTES = (
    "n (A, B): the seeds of each arm that reached the step, as in the table. "
    "P(A > B): the probability that a seed of A ends above a seed of B at the step, ties counting "
    "half (rliable's probability of improvement; 0.5: no difference, 1: every seed of A above every "
    "seed of B), with a 95% bootstrap interval that resamples each arm's seeds; with 2-3 seeds per "
    "arm it is wide, and an interval at [1.00, 1.00] only says that no resample of so few seeds "
    "reverses the order.")


def table_markdown(tab: dict, steps: list[int], paper: bool, pairs: list[Pair] | None = None) -> str:
    """The table as Markdown (one row per task, method and step), the paper's numbers beside ours
    when ``paper``, its notes, and the table of probabilities of improvement (``pairs``, default
    ``improvement_rows(tab, steps)``)."""
    head = ["task", "method", "source", "step", "n", "mean +- se", "IQM [95% CI]", "last 3"]
    head += ["paper"] if paper else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (task, method), cells in tab.items():
        for s in steps:
            c = cells[s]
            row = [task, method, c.source, step_label(s), _fmt_n(c), _fmt(c), _fmt_estimate(c.iqm),
                   "missing" if c.last3 is None else f"{c.last3:.0f}"]
            if paper:
                pv = paper_value(task, base_label(method), s)
                row.append(f"{pv[0]:.0f} +- {pv[1]:.0f}" if pv else "")
            lines.append("| " + " | ".join(row) + " |")
    cells = [c for cells in tab.values() for c in cells.values()]
    lines += ["", TABLE_NOTES]
    if any(c.missing for c in cells):
        lines.append("\\* some seeds have not reached this step yet: they are left out of n, of "
                     "every value and of P(A > B) (see `missing` in table.csv).")
    pairs = improvement_rows(tab, steps) if pairs is None else pairs
    if pairs:
        lines += ["", pairs_markdown(pairs), "", PAIR_NOTES]
    return "\n".join(lines)


@dataclass
class Pair:
    """P(A > B) of two arms of one task at one step."""

    task: str
    a: str
    b: str
    step: int
    n_a: int             # seeds of A that reached the step
    n_b: int
    runs_a: int          # all seeds of A
    runs_b: int
    estimate: Estimate


def _arm_rank(label: str) -> int:
    """Order of the arms in a pair: transfer arms first, then other methods, then the scratch baselines."""
    if label.startswith("transfer["):
        return 0
    return 2 if "(transfer baseline)" in label or base_label(label) in ("pixel-sac", "rad") else 1


def improvement_rows(tab: dict, steps: list[int]) -> list[Pair]:
    """P(A > B) for every pair of arms of the same task at every step, A the arm ranked first
    (transfer, then other methods, then the pixel-sac/rad baselines; by label within a rank),
    over the seeds of each that reached the step (the table's n)."""
    by_task: dict[str, list[str]] = defaultdict(list)
    for task, method in tab:
        by_task[task].append(method)
    out = []
    for task, arms in sorted(by_task.items()):
        arms = sorted(arms, key=lambda m: (_arm_rank(m), m))
        for i, a in enumerate(arms):
            for b in arms[i + 1:]:
                for s in steps:
                    ca, cb = tab[(task, a)][s], tab[(task, b)][s]
                    if ca.values and cb.values:
                        out.append(Pair(task, a, b, s, ca.n, cb.n, ca.wanted, cb.wanted,
                                        probability_of_improvement(ca.values, cb.values)))
    return out


def pairs_markdown(pairs: list[Pair]) -> str:
    """The probabilities of improvement as a Markdown table."""
    lines = ["| task | A | B | step | n (A, B) | P(A > B) [95% CI] |", "|---|---|---|---|---|---|"]
    for p in pairs:
        n = f"{_n_of(p.n_a, p.runs_a)}, {_n_of(p.n_b, p.runs_b)}"
        lines.append(f"| {p.task} | {p.a} | {p.b} | {step_label(p.step)} | {n} | {_fmt_estimate(p.estimate, 2)} |")
    return "\n".join(lines)


def pairs_csv(pairs: list[Pair]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["task", "a", "b", "step", "n_a", "n_b", "p_a_above_b", "low", "high", "runs_a", "runs_b"])
    for p in pairs:
        e = p.estimate
        w.writerow([p.task, p.a, p.b, p.step, p.n_a, p.n_b, e.value,
                    "" if e.low is None else e.low, "" if e.high is None else e.high,
                    p.runs_a, p.runs_b])
    return buf.getvalue()


def _blank(value: float | None) -> float | str:
    return "" if value is None else value


def table_csv(tab: dict, steps: list[int]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["task", "method", "source", "step", "mean", "se", "n_seeds", "n_runs", "iqm", "iqm_low",
                "iqm_high", "last3_mean", "missing", "paper_mean", "paper_se"])
    for (task, method), cells in tab.items():
        for s in steps:
            c, pv = cells[s], paper_value(task, base_label(method), s)
            est = c.iqm or Estimate(float("nan"))
            w.writerow([task, method, c.source, s, _blank(c.mean), _blank(c.se), c.n, c.wanted,
                        "" if c.iqm is None else est.value, _blank(est.low), _blank(est.high),
                        _blank(c.last3), ";".join(c.missing), pv[0] if pv else "", pv[1] if pv else ""])
    return buf.getvalue()


def compute_markdown(runs: list[Run]) -> str:
    """Seconds per 1000 env steps (train.csv wall time, evaluations included) per task, method and
    device: seeds of one arm run on two machines get a row each, never one mean over both."""
    groups: dict[tuple[str, str, str], list[Run]] = defaultdict(list)
    for r in runs:
        if r.seconds_per_1k is not None:
            groups[(r.task, r.method, r.device)].append(r)
    lines = ["| task | method | s / 1000 env steps | runs | device | paper (authors' code, RTX 2080, range over tasks) |",
             "|---|---|---|---|---|---|"]
    for (task, method, device), group in sorted(groups.items()):
        secs = [r.seconds_per_1k for r in group]
        paper = PAPER_COMPUTE.get(base_label(method))
        ref = f"{paper[0]}-{paper[1]}" if paper else ""
        lines.append(f"| {task} | {method} | {np.mean(secs):.1f} | {len(group)} | {device} | {ref} |")
    return "\n".join(lines)


def draws_seeds(n: int) -> bool:
    """Whether a method's curve shows each of its ``n`` seeds (thin lines) instead of a t band."""
    return n < SEED_LINES_BELOW


def _spread_title(counts: list[int]) -> str:
    """What the curves' lines and bands are, for the title."""
    if all(n == 1 for n in counts):
        return "one seed per method, no band"
    parts = ["mean over seeds"]
    if any(1 < n < SEED_LINES_BELOW for n in counts):
        parts.append("thin lines: seeds")
    if any(not draws_seeds(n) for n in counts):
        parts.append("band: 95% t interval over n seeds")
    if any(n == 1 for n in counts):
        parts.append("n=1: no band")
    return "; ".join(parts)


def curves_figure(runs: list[Run], task: str, paper_range: bool = False):
    """The figure of ``curves_png``: per method the mean over seeds, each seed as a thin line under
    it with fewer than 5 seeds, else a 95% t band; one palette colour per method (a transfer arm
    takes its source method's, dashed frozen, dash-dotted finetuned), and a marker per arm where
    several share a colour and style (``_variant_markers``)."""
    by_method = {k[1]: g for k, g in _groups([r for r in runs if r.task == task]).items()}
    # the legend goes below the axes, one line per arm, so that it never hides a curve
    fig = new_figure(7, 4.5 + LEGEND_LINE_IN * len(by_method))
    ax = fig.add_subplot()
    markers = _variant_markers(by_method)
    counts = []
    for index, (method, group) in enumerate(by_method.items()):
        steps, mean, half = mean_band([dict(r.evals) for r in group])
        if not len(steps):
            continue
        counts.append(len(group))
        color, style = method_color(group[0].color_method, index), LINE_STYLES[group[0].mode]
        ax.plot(steps, mean, color=color, linestyle=style, linewidth=2, marker=markers[method], markersize=5,
                label=f"{method} (n={len(group)})")
        if len(group) > 1 and draws_seeds(len(group)):
            for r in group:
                ax.plot([s for s, _ in r.evals], [v for _, v in r.evals], color=color, linestyle=style,
                        linewidth=0.7, alpha=0.5)
        elif len(group) > 1:
            ax.fill_between(steps, mean - half, mean + half, color=color, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("eval return")
    if paper_range:
        ax.set_ylim(*PAPER_RANGE)
    ax.set_title(f"{task}: {_spread_title(counts)}", fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0, -0.12), borderaxespad=0, frameon=False)
    fig.tight_layout()
    return fig


def _variant_markers(by_method: dict[str, list[Run]]) -> dict[str, str | None]:
    """A marker per arm where arms share a colour and line style (one method in two settings,
    e.g. ``cody [amp=true]`` and ``cody [amp=false]``), so that each line is told apart; None
    for an arm whose colour and style are its own."""
    kinds = {m: (g[0].color_method, g[0].mode) for m, g in by_method.items()}
    shared = defaultdict(list)
    for method, kind in kinds.items():
        shared[kind].append(method)
    return {m: VARIANT_MARKERS[shared[k].index(m) % len(VARIANT_MARKERS)] if len(shared[k]) > 1 else None
            for m, k in kinds.items()}


def curves_png(runs: list[Run], task: str, path: Path, paper_range: bool = False) -> Path:
    """Write ``curves_figure`` of ``task`` as PNG."""
    return save_figure(curves_figure(runs, task, paper_range), path)


@dataclass
class ReportResult:
    """What ``make_report`` wrote, and the table it printed."""

    table_md: Path
    table_csv: Path
    improvement_csv: Path
    compute_md: Path
    curves: list[Path]
    markdown: str
    conjecture: list[Path] = field(default_factory=list)


def frozen_finals(runs: list[Run], step: int) -> list[Transfer]:
    """Per frozen source encoder (by its digest, ``encoder_digest``; by name where it has none):
    its method and the return at ``step`` of each seed that reached it (``reached``)."""
    out: dict[tuple[str | None, str], Transfer] = {}
    for r in runs:
        value = value_at(r.evals, step) if reached(r.evals, step, r.eval_every) else None
        if r.mode == "frozen" and r.encoder and value is not None:
            digest = encoder_digest(run_files.read_json(r.path), r.path)
            key = (digest, "" if digest else r.encoder)
            out.setdefault(key, Transfer(r.encoder, digest, r.color_method)).finals.append(value)
    return list(out.values())


def conjecture_files(runs: list[Run], markov_json: Path, step: int, out: Path) -> list[Path]:
    """conjecture.md, .csv and .png: the frozen encoders' transfer return at ``step`` beside their
    Markov measures (``analysis.conjecture``), joined by the encoder's digest (``encoder_digest``,
    ``markov_digest``).

    Raises:
        UsageError: ``markov_json`` unreadable, or no frozen encoder of the runs in it.
    """
    from .analysis import conjecture

    try:
        markov = json.loads(Path(markov_json).read_text())
    except (OSError, ValueError) as e:
        raise UsageError(f"--markov {markov_json}: not a markov.json ({e})") from None
    rows = [{**r, "digest": markov_digest(r)} for r in markov.get("rows", []) if isinstance(r, dict)]
    pts, unmatched = conjecture.points(frozen_finals(runs, step), {**markov, "rows": rows})
    if not pts:
        raise UsageError(f"--markov {markov_json}: none of its encoders is a frozen transfer source here "
                         f"(unmatched: {', '.join(unmatched) or 'none'})")
    corr = conjecture.correlations(pts)
    md = conjecture.markdown(pts, corr, step_label(step))
    if unmatched:
        md += "\n\nWithout a partner (no frozen transfer, or no Markov row): " + ", ".join(unmatched) + "."
    return [atomic_write_text(out / "conjecture.md", md + "\n"),
            atomic_write_text(out / "conjecture.csv", conjecture.to_csv(pts)),
            conjecture.scatter_png(pts, corr, out / "conjecture.png", step_label(step))]


def make_report(root: str | Path, at: list[int] | None = None, out: str | Path | None = None,
                paper: bool = True, paper_range: bool = False, markov: str | Path | None = None) -> ReportResult:
    """Read every run under ``root`` and write table.md, table.csv, improvement.csv,
    curves_<task>.png and compute.md; with ``markov``, conjecture.md/.csv/.png too.

    Raises:
        UsageError: ``root`` missing or holding no run folders, or a step below 1.
    """
    cfg = ReportConfig(str(root), sorted(at or [100_000, 500_000]), None if out is None else str(out), paper,
                       paper_range, None if markov is None else str(markov))
    cfg.validate()
    root, steps = Path(root), cfg.at
    runs = find_runs(root)
    if not runs:
        raise UsageError(f"no run folders (config.json + eval.csv) under {root}")
    out = Path(out) if out else root / "report"
    tab = table(runs, steps)
    pairs = improvement_rows(tab, steps)
    md = table_markdown(tab, steps, paper, pairs)
    curves = [curves_png(runs, task, out / f"curves_{task}.png", paper_range)
              for task in sorted({r.task for r in runs})]
    extra = conjecture_files(runs, Path(markov), steps[-1], out) if markov else []
    return ReportResult(atomic_write_text(out / "table.md", md + "\n"),
                        atomic_write_text(out / "table.csv", table_csv(tab, steps)),
                        atomic_write_text(out / "improvement.csv", pairs_csv(pairs)),
                        atomic_write_text(out / "compute.md", compute_markdown(runs) + "\n"), curves, md, extra)
