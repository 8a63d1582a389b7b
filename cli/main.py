"""Entry point of the `cody` command: sets MUJOCO_GL, registers the sub-commands."""

from __future__ import annotations

import os

import typer

from .bench_cmd import register as register_bench
from .browse_cmd import register as register_browse
from .evaluate_cmd import register as register_evaluate
from .gym_cmd import register as register_gym
from .inspect_cmd import register as register_inspect
from .markov_cmd import register as register_markov
from .sweep_cmd import register as register_sweep
from .train_cmd import register as register_train
from .transfer_cmd import register as register_transfer
from .tsne_cmd import register as register_tsne
from .video_cmd import register as register_video

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_show_locals=False,
                  help="Train CoDy agents from pixels and analyse their encoders.")
register_train(app)
register_bench(app)
register_tsne(app)
register_video(app)
register_evaluate(app)
register_markov(app)
register_transfer(app)
register_browse(app)
register_inspect(app)
register_sweep(app)
register_gym(app)


@app.callback()
def _root() -> None:
    """Train CoDy agents from pixels and analyse their encoders."""


def main() -> None:
    """Console entry point."""
    # headless rendering; set here, never at library import
    os.environ.setdefault("MUJOCO_GL", "egl")
    app()


if __name__ == "__main__":
    main()
