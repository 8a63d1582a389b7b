"""`cody transfer`: freeze a trained encoder and learn a new task on it, against a scratch baseline."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cody_tools.transfer import PAPER_PAIRS, TransferConfig, run_transfer

from .common import handle_errors


@handle_errors
def transfer_command(
    src: str = typer.Option(..., help="Task the encoder was trained on, e.g. walker-walk."),
    dst: str = typer.Option(..., help="Task to learn on the frozen encoder, e.g. walker-run."),
    ckpt: Optional[Path] = typer.Option(None, help="encoder.pt (default: checkpoints/<src>-<method>-seed<N>/encoder.pt)."),
    method: str = typer.Option("cody", help="Method of the source run (names the default checkpoint)."),
    seed: int = typer.Option(1, help="Seed of both new agents."),
    steps: Optional[int] = typer.Option(None, help="Environment steps on dst (default: the preset's)."),
    preset: str = typer.Option("paper", help="paper, cpu or smoke."),
    baseline: str = typer.Option("pixel-sac", help="Scratch baseline on dst: pixel-sac (the paper's, no augmentation), rad (SAC + random shifts) or none."),
    finetune: bool = typer.Option(False, "--finetune", help="Train the encoder too (not in the paper)."),
    run_dir: Optional[Path] = typer.Option(None, help="Output folder (default: checkpoints/transfer-<src>-to-<dst>-<method>-seed<N>)."),
    allow_cross_domain: bool = typer.Option(False, "--allow-cross-domain", help="Permit src and dst of different domains."),
    resume: bool = typer.Option(False, "--resume", help="Continue interrupted runs from their snapshots."),
    force: bool = typer.Option(False, "--force", help="Replace this seed's existing runs."),
    eval_every: Optional[int] = typer.Option(None, help="Evaluate every this many env steps (default: the preset's)."),
    batch_size: Optional[int] = typer.Option(None, help="Batch size (default: the preset's or the task's)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show progress bars."),
) -> None:
    """Learn dst with the src encoder frozen, and a baseline (pixel-sac) from scratch with the same budget.

    The paper's pairs: PAIRS.
    """
    overrides = {k: v for k, v in {"eval_every": eval_every, "batch_size": batch_size}.items() if v is not None}
    cfg = TransferConfig(src=src, dst=dst, ckpt=str(ckpt) if ckpt else None, method=method, seed=seed,
                         steps=steps, preset=preset, baseline=baseline, finetune=finetune,
                         run_dir=str(run_dir) if run_dir else None, allow_cross_domain=allow_cross_domain,
                         resume=resume, force=force, progress=progress, overrides=overrides)
    result = run_transfer(cfg)
    typer.echo(result.summary)
    typer.echo(f"curves: {result.plot}")
    typer.echo(f"runs:   {result.run_dir}")


transfer_command.__doc__ = transfer_command.__doc__.replace(
    "PAIRS", ", ".join(f"{a} -> {b}" for a, b in PAPER_PAIRS))


def register(app: typer.Typer) -> None:
    """Add `transfer` to the app."""
    app.command("transfer")(transfer_command)
