"""`cody markov`: how Markov each checkpoint's latent space is, on shared observations."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from cody_tools.analysis.markov_run import MarkovConfig, format_table, run_markov

from .common import handle_errors


@handle_errors
def markov_command(
    checkpoints: List[Path] = typer.Argument(..., help="encoder.pt files (or run folders); one task or several."),
    episodes: int = typer.Option(10, help="Episodes to roll out; 30% are held out for the metrics."),
    history: int = typer.Option(2, help="Past steps the history regressor of the Markov gap sees."),
    model: str = typer.Option("ridge", help="Regressor: ridge (penalty by leave-one-out) or mlp."),
    policy: Optional[str] = typer.Option(None, help="trained or random (default: trained when the first checkpoint has policy.pt)."),
    seed: int = typer.Option(0, help="Seed of rollouts, split and bootstrap."),
    out: Optional[Path] = typer.Option(None, help="Output folder (default: <first run folder>/analysis)."),
) -> None:
    """Prediction error, Markov gap, state probes and the own model's error, with 95% intervals."""
    cfg = MarkovConfig(checkpoints=[str(c) for c in checkpoints], episodes=episodes, history=history,
                       model=model, policy=policy, seed=seed, out=str(out) if out else None)
    result = run_markov(cfg)
    typer.echo(format_table(result.rows))
    typer.echo(f"\nregressor: {model}; intervals: 95% bootstrap over held-out episodes")
    typer.echo(f"table: {result.json_path}")
    typer.echo(f"plot:  {result.png_path}")


def register(app: typer.Typer) -> None:
    """Add `markov` to the app."""
    app.command("markov")(markov_command)
