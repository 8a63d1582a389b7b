"""`cody markov`: how Markov each checkpoint's latent space is, on shared observations."""

from __future__ import annotations

import typer

from cody_tools.analysis.markov_config import MarkovConfig

from .common import add_command, config_command


@config_command(MarkovConfig)
def markov_command(cfg: MarkovConfig) -> None:
    """Next-state error and history gains (one target for every encoder), self-prediction CMI,
    state probes and the own model's error, with 95% intervals and paired differences."""
    from cody_tools.analysis.markov_run import format_paired, format_table, interval_note, run_markov

    result = run_markov(cfg)
    typer.echo(format_table(result.rows))
    if result.paired:
        typer.echo("\npaired differences (A - B, on the same episodes, 95% paired intervals):\n")
        typer.echo(format_paired(result.paired, result.rows))
    policies = sorted({r["policy"] for r in result.rows})
    typer.echo(f"\nrollouts: {cfg.episodes} episodes of {'; '.join(policies)}")
    split_note = (f"; {cfg.splits} partitions (value: their mean, sd: their spread, not in the interval)"
                  if cfg.splits > 1 else "; 1 partition")
    typer.echo(f"regressor: {cfg.model}; every episode held out once (3 folds){split_note}; "
               f"{interval_note(cfg.trim, min(r['heldout_episodes'] for r in result.rows))}")
    for line in result.warnings:
        typer.echo(f"warning: {line}", err=True)
    typer.echo(f"table: {result.json_path}")
    typer.echo(f"plot:  {result.png_path}")


def register(app: typer.Typer) -> None:
    """Add `markov` to the app."""
    add_command(app, "markov", markov_command)
