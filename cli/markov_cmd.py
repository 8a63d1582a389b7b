"""`cody markov`: how Markov each checkpoint's latent space is, on shared observations."""

from __future__ import annotations

import typer

from cody_tools.analysis.markov_run import MarkovConfig, format_table, run_markov

from .common import config_command


@config_command(MarkovConfig)
def markov_command(cfg: MarkovConfig) -> None:
    """Prediction error, Markov gap, state probes and the own model's error, with 95% intervals."""
    result = run_markov(cfg)
    typer.echo(format_table(result.rows))
    policies = sorted({r["policy"] for r in result.rows})
    typer.echo(f"\nrollouts: {cfg.episodes} episodes of {'; '.join(policies)}")
    typer.echo(f"regressor: {cfg.model}; intervals: 95% bootstrap over the held-out episodes")
    for line in result.warnings:
        typer.echo(f"warning: {line}", err=True)
    typer.echo(f"table: {result.json_path}")
    typer.echo(f"plot:  {result.png_path}")


def register(app: typer.Typer) -> None:
    """Add `markov` to the app."""
    app.command("markov")(markov_command)
