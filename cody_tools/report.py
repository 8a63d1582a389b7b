"""`cody report`: tables, curves and compute figures from every run folder under a root."""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import UsageError
from .analysis.plots import mean_band, new_figure, save_figure
from .fileio import atomic_write_text
from . import runs as run_files
from .config import preset_of
from .envs import TASKS
from .methods import METHODS, trained_as
from .options import option
from .paper import PAPER_COMPUTE, paper_value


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


@dataclass
class Cell:
    """One (task, method, step) entry of the table."""

    mean: float | None
    se: float | None
    n: int
    wanted: int
    missing: list[str] = field(default_factory=list)   # run folders without an eval at or before the step


def _method_label(cfg: dict, path: Path) -> str:
    # a transfer run trains pixel-sac heads on a loaded encoder: named by its source, not its folder
    if cfg.get("encoder_init"):
        mode = "finetuned" if not cfg.get("freeze_encoder", True) else "frozen"
        return f"transfer[{mode} {_transfer_source(cfg, path)}]"
    method = trained_as(cfg)
    if run_files.transfer_arm_of(path) == "baseline":
        return f"{method} (transfer baseline)"
    return method


def _transfer_source(cfg: dict, path: Path) -> str:
    """'<method> from <task>' of a transfer run's encoder: from its seed's transfer.json, else the
    source run's config.json, else the source folder's name (``<task>-<method>[-seed<N>]``)."""
    info = path.parent / run_files.TRANSFER_INFO
    if run_files.transfer_arm_of(path) and info.is_file():
        data = run_files.read_json(path.parent, run_files.TRANSFER_INFO)
        if "source_task" in data and "source_method" in data:
            return f"{data['source_method']} from {data['source_task']}"
    src = Path(cfg["encoder_init"]).parent
    if (src / run_files.CONFIG).is_file():
        data = run_files.read_json(src)
        if "task" in data and "method" in data:
            return f"{trained_as(data)} from {data['task']}"
    parsed = run_files.parse_run_name(src.name, TASKS, METHODS)
    return f"{parsed[1]} from {parsed[0]}" if parsed else src.name


def _signature(cfg: dict) -> dict[str, str]:
    """The settings beside the method label that make two runs different experiments."""
    sig = {"preset": preset_of(cfg)}
    if cfg.get("method") in METHODS and METHODS[cfg["method"]].objectives:
        sig["aux_lr"] = str(cfg.get("aux_lr", cfg.get("encoder_lr", "?")))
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


def base_label(label: str) -> str:
    """A label without the settings ``name_differences`` added (for the paper's numbers)."""
    return label.split(" [")[0]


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
                        rows, run_files.seconds_per_1k(folder), device, _signature(cfg)))
    name_differences(runs)
    return runs


def value_at(evals: list[tuple[int, float]], step: int) -> float | None:
    """The return of the last evaluation at or before ``step`` (None if there is none)."""
    before = [v for s, v in evals if s <= step]
    return before[-1] if before else None


def reached(evals: list[tuple[int, float]], step: int, tolerance: int = 0) -> bool:
    """Whether the run evaluated at (or within ``tolerance`` below) ``step``."""
    return any(step - tolerance <= s <= step for s, _ in evals)


def table(runs: list[Run], steps: list[int]) -> dict[tuple[str, str], dict[int, Cell]]:
    """Mean and standard error over seeds of the return at each step, per (task, method)."""
    groups: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        groups[(r.task, r.method)].append(r)
    out = {}
    for key, group in sorted(groups.items()):
        out[key] = {}
        for step in steps:
            vals, missing = [], []
            for r in group:
                v = value_at(r.evals, step)
                if not reached(r.evals, step, tolerance=max(1, step // 100)):
                    missing.append(str(r.path))
                if v is not None:
                    vals.append(v)
            mean = float(np.mean(vals)) if vals else None
            se = float(np.std(vals, ddof=1) / math.sqrt(len(vals))) if len(vals) > 1 else None  # one seed: no error
            out[key][step] = Cell(mean, se, len(vals), len(group), missing)
    return out


def _fmt(cell: Cell) -> str:
    if cell.mean is None:
        return "missing"
    mark = " *" if cell.missing else ""
    spread = f" +- {cell.se:.0f}" if cell.se is not None else ""
    return f"{cell.mean:.0f}{spread} (n={cell.n}){mark}"


def step_label(step: int) -> str:
    """100000 -> '100K'; steps that are not whole thousands stay as they are."""
    return f"{step // 1000}K" if step % 1000 == 0 else str(step)


def table_markdown(tab: dict, steps: list[int], paper: bool) -> str:
    """The table as Markdown, the paper's numbers beside ours when ``paper``."""
    head = ["task", "method"]
    for s in steps:
        head.append(step_label(s))
        if paper:
            head.append(f"paper {step_label(s)}")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (task, method), cells in tab.items():
        row = [task, method]
        for s in steps:
            row.append(_fmt(cells[s]))
            if paper:
                pv = paper_value(task, base_label(method), s)
                row.append(f"{pv[0]:.0f} +- {pv[1]:.0f}" if pv else "")
        lines.append("| " + " | ".join(row) + " |")
    if any(c.missing for cells in tab.values() for c in cells.values()):
        lines.append("\n\\* some runs have no evaluation at this step yet; the value uses their last "
                     "evaluation before it (see `missing` in table.csv).")
    return "\n".join(lines)


def table_csv(tab: dict, steps: list[int]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["task", "method", "step", "mean", "se", "n_seeds", "n_runs", "missing", "paper_mean", "paper_se"])
    for (task, method), cells in tab.items():
        for s in steps:
            c, pv = cells[s], paper_value(task, base_label(method), s)
            w.writerow([task, method, s, "" if c.mean is None else c.mean, "" if c.se is None else c.se,
                        c.n, c.wanted, ";".join(c.missing), pv[0] if pv else "", pv[1] if pv else ""])
    return buf.getvalue()


def compute_markdown(runs: list[Run]) -> str:
    """Seconds per 1000 env steps (train.csv wall time, evaluations included) per task and method."""
    groups: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        if r.seconds_per_1k is not None:
            groups[(r.task, r.method)].append(r)
    lines = ["| task | method | s / 1000 env steps | runs | device | paper (authors' code, RTX 2080, range over tasks) |",
             "|---|---|---|---|---|---|"]
    for (task, method), group in sorted(groups.items()):
        secs = [r.seconds_per_1k for r in group]
        devices = ", ".join(sorted({r.device for r in group}))
        paper = PAPER_COMPUTE.get(method.split("[")[0])
        ref = f"{paper[0]}-{paper[1]}" if paper else ""
        lines.append(f"| {task} | {method} | {np.mean(secs):.1f} | {len(group)} | {devices} | {ref} |")
    return "\n".join(lines)


def curves_png(runs: list[Run], task: str, path: Path) -> Path:
    """Mean and 95% confidence band (t over seeds) of the eval return per method."""
    fig = new_figure(7, 4.5)
    ax = fig.add_subplot()
    by_method: dict[str, list[Run]] = defaultdict(list)
    for r in runs:
        if r.task == task:
            by_method[r.method].append(r)
    for method, group in sorted(by_method.items()):
        steps, mean, half = mean_band([dict(r.evals) for r in group])
        if not len(steps):
            continue
        ax.plot(steps, mean, label=f"{method} (n={len(group)})")
        ax.fill_between(steps, mean - half, mean + half, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("eval return")
    ax.set_ylim(-25, 1025)  # DMC returns lie in [0, 1000]; a t band over 2 seeds reaches far past them
    ax.set_title(f"{task} (mean and 95% t band over seeds)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


@dataclass
class ReportResult:
    """What ``make_report`` wrote, and the table it printed."""

    table_md: Path
    table_csv: Path
    compute_md: Path
    curves: list[Path]
    markdown: str


def parse_steps(text: str) -> list[int]:
    """'100000,500000' -> [100000, 500000]."""
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UsageError(f"--at '{text}' is not a comma-separated list of env steps") from None


@dataclass
class ReportConfig:
    """Options of ``make_report`` (and `cody report`)."""

    root: str = option(..., "Folder to search for run folders (config.json + eval.csv).", argument=True)
    at: list[int] = option([100_000, 500_000], "Comma-separated env steps of the table.", parse=parse_steps)
    out: str | None = option(None, "Output folder (default: ROOT/report).")
    paper: bool = option(True, "Show the paper's numbers beside ours.")

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        if not Path(self.root).is_dir():
            raise UsageError(f"{self.root} is not a folder")
        if not self.at or any(s < 1 for s in self.at):
            raise UsageError(f"--at steps must be positive, got {self.at}")


def make_report(root: str | Path, at: list[int] | None = None, out: str | Path | None = None,
                paper: bool = True) -> ReportResult:
    """Read every run under ``root`` and write table.md, table.csv, curves_<task>.png, compute.md.

    Raises:
        UsageError: ``root`` missing or holding no run folders, or a step below 1.
    """
    cfg = ReportConfig(str(root), sorted(at or [100_000, 500_000]), None if out is None else str(out), paper)
    cfg.validate()
    root, steps = Path(root), cfg.at
    runs = find_runs(root)
    if not runs:
        raise UsageError(f"no run folders (config.json + eval.csv) under {root}")
    out = Path(out) if out else root / "report"
    tab = table(runs, steps)
    md = table_markdown(tab, steps, paper)
    curves = [curves_png(runs, task, out / f"curves_{task}.png") for task in sorted({r.task for r in runs})]
    return ReportResult(atomic_write_text(out / "table.md", md + "\n"),
                        atomic_write_text(out / "table.csv", table_csv(tab, steps)),
                        atomic_write_text(out / "compute.md", compute_markdown(runs) + "\n"), curves, md)
