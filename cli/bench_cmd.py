"""`cody bench`: time the update step of each method, replay sampling and env stepping."""

from __future__ import annotations

import json

import typer

from cody_tools.bench import BenchConfig, format_table, run_bench

from .common import handle_errors


@handle_errors
def bench_command(
    task: str = typer.Option("cartpole-swingup", help="Task whose action space and env are used."),
    methods: str = typer.Option("cody,curl,pixel-sac,rad", help="Comma-separated methods; pixel-sac is always added for the ratios."),
    encoder_updates: str = typer.Option("separate,joint", help="Encoder updates to time for methods with an auxiliary loss (separate, joint); joint rows are labelled name[joint]."),
    reference: bool = typer.Option(True, "--reference/--no-reference", help="Also time CoDy with the authors' pass structure (3 online fwd, 3 target fwd, 2 bwd), for the x authors' passes column."),
    batch: int = typer.Option(128, help="Batch size of every update."),
    device: str = typer.Option("auto", help="auto, cpu or cuda."),
    repeats: int = typer.Option(10, help="Timed updates per method (after warm-up)."),
    warmup: int = typer.Option(2, help="Untimed updates per method first."),
    env_steps: int = typer.Option(50, help="Timed environment steps."),
    amp: bool = typer.Option(False, "--amp", help="bfloat16 autocast."),
    compile: bool = typer.Option(False, "--compile", help="torch.compile the encoders (compiles first)."),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as JSON on stdout instead of a table."),
) -> None:
    """Measure ms per update for each method, their ratio to pixel-sac, sampling and env step times."""
    cfg = BenchConfig(task=task, methods=[m.strip() for m in methods.split(",") if m.strip()],
                      encoder_updates=[u.strip() for u in encoder_updates.split(",") if u.strip()],
                      reference=reference, batch=batch, device=device, repeats=repeats, warmup=warmup,
                      env_steps=env_steps, amp=amp, compile=compile)
    say = None if as_json else (lambda msg: typer.echo(f"  {msg}", err=True))
    result = run_bench(cfg, progress=say)
    typer.echo(json.dumps(result, indent=2) if as_json else format_table(result))


def register(app: typer.Typer) -> None:
    """Add `bench` to the app."""
    app.command("bench")(bench_command)
