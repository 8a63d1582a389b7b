"""Entry point of the `cody` command: sets MUJOCO_GL, registers the sub-commands.

Importing this imports each command's options (torch-free config modules), never its work: a
command imports its library code when it runs, so ``--help`` and a mistyped option answer at once
(``tests/test_cli_startup.py``).
"""

from __future__ import annotations

import functools
import os
import sys
from typing import Any, Sequence

import typer

from . import common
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


@functools.lru_cache(maxsize=1)
def _command() -> Any:
    """The click command typer builds from ``app`` (built once)."""
    return typer.main.get_command(app)


def _given(args: list[str], opts: Sequence[str]) -> str | None:
    """The value given on the command line to an option named by ``opts`` (the last one)."""
    found = None
    for i, arg in enumerate(args):
        name, eq, value = arg.partition("=")
        if name in opts:
            found = value if eq else (args[i + 1] if i + 1 < len(args) else None)
    return found


def _one_line(exc: typer.TyperException, args: list[str]) -> str:
    """A command-line usage error as one line (the bad value named), with the command's --help."""
    message = " ".join(exc.format_message().split())
    value = _given(args, getattr(getattr(exc, "param", None), "opts", None) or [])
    if isinstance(exc, typer.BadParameter) and value is not None:
        message = f"{message.rstrip('.')}, got {value!r}"
    ctx = getattr(exc, "ctx", None)
    hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
    return f"error: {message}{hint}"


def run(argv: Sequence[str] | None = None) -> int:
    """Run ``cody`` with ``argv`` (default: the process's) and return its exit code.

    Usage errors of the command line itself (an unknown option or command, a value of the wrong
    type) are one line on stderr and exit 2, like the toolkit's own; ``--help`` exits 0, and a
    command given no arguments where it needs some shows its help and exits 2.
    """
    # headless rendering; set here, never at library import
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = list(sys.argv[1:] if argv is None else argv)
    common.COMMAND_ARGS = args
    try:
        code = _command().main(args=args, prog_name="cody", standalone_mode=False)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        return 1
    except typer.TyperException as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":
            run([*args, "--help"])
            return 2
        typer.echo(_one_line(exc, args), err=True)
        return getattr(exc, "exit_code", 2)
    return code if isinstance(code, int) else 0


def main() -> None:
    """Console entry point."""
    sys.exit(run())


if __name__ == "__main__":
    main()
