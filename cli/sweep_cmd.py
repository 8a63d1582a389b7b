"""`cody sweep` (a grid of runs on Ray) and `cody report` (tables and curves of a sweep root)."""

from __future__ import annotations

import typer

from cody_tools.report_config import ReportConfig
from cody_tools.sweep import SweepConfig

from .common import add_command, config_command, exit_stopped


@config_command(SweepConfig, train_options=("task", "method", "seed", "steps", "progress"))
def sweep_command(cfg: SweepConfig) -> None:
    """Train every task x method x seed as Ray tasks; finished runs are skipped, interrupted ones resumed,
    and the runs of a Ray node lost mid-sweep resubmitted to the nodes left (from their last snapshot).

    Any training-config field (e.g. --batch-size, --amp, --aux-lr) applies to every run.
    """
    from rich.console import Console
    from rich.live import Live

    from cody_tools.sweep import run_sweep, status_table, summarize

    console = Console(stderr=True)
    with Live(console=console, refresh_per_second=2) as live:
        root_dir, specs = run_sweep(cfg, on_update=lambda s: live.update(status_table(s)))
    typer.echo(summarize(specs))
    typer.echo(f"sweep folder: {root_dir} (sweep.json); make the tables with: cody report {root_dir}")
    if any(s.state == "failed" for s in specs):
        raise typer.Exit(1)
    left = [s for s in specs if s.state in ("stopped", "pending")]
    if left:
        exit_stopped(f"sweep stopped gracefully with {len(left)} of {len(specs)} runs unfinished (each stopped one "
                     "wrote a snapshot)", resume=False)


@config_command(ReportConfig)
def report_command(cfg: ReportConfig) -> None:
    """Tables (mean +- standard error, IQM, last-3 mean, probability of improvement), curves per task, compute."""
    from cody_tools.report import make_report

    result = make_report(cfg.root, cfg.at, cfg.out, cfg.paper, cfg.paper_range, cfg.markov)
    typer.echo(result.markdown)
    typer.echo(f"\ntable:   {result.table_md}, {result.table_csv}, {result.improvement_csv}")
    typer.echo(f"curves:  {', '.join(str(c) for c in result.curves)}")
    typer.echo(f"compute: {result.compute_md}")
    if result.conjecture:
        typer.echo(f"conjecture: {', '.join(str(c) for c in result.conjecture)}")


def register(app: typer.Typer) -> None:
    """Add `sweep` and `report` to the app."""
    add_command(app, "sweep", sweep_command)
    add_command(app, "report", report_command)
