"""`cody bench`: time the update step of each method, replay sampling and env stepping."""

from __future__ import annotations

import json

import typer

from cody_tools.bench_config import BenchConfig

from .common import add_command, config_command


@config_command(BenchConfig)
def bench_command(cfg: BenchConfig, as_json: bool = typer.Option(
        False, "--json", help="Print the figures as JSON on stdout instead of a table.")) -> None:
    """Measure ms per update for each method, their ratios to pixel-sac and to the authors' pass
    structure, sampling and env step times."""
    from cody_tools.bench import format_table, run_bench

    say = None if as_json else (lambda msg: typer.echo(f"  {msg}", err=True))
    result = run_bench(cfg, progress=say)
    typer.echo(json.dumps(result, indent=2) if as_json else format_table(result))


def register(app: typer.Typer) -> None:
    """Add `bench` to the app."""
    add_command(app, "bench", bench_command)
