"""Helpers shared by the commands: error mapping and config options built from dataclasses."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import sys
import warnings
from typing import Any, Callable, List, Optional

import typer

from cody_tools.errors import CheckpointError, CheckpointWarning, NonFiniteLossError, UsageError, WriteFailedError
from cody_tools.config import TrainConfig
from cody_tools.options import field_default, flag_name

USAGE_ERRORS = (UsageError, CheckpointError)  # UnknownTaskError is a UsageError


def help_texts(doc: str) -> tuple[str, str]:
    """A command's ``--help`` text and its one line in ``cody --help``, from its docstring.

    Each paragraph's lines are joined into one (typer keeps a docstring's line breaks, which
    would break a sentence where the source wrapped it); the one line is the first paragraph.
    """
    paragraphs = [" ".join(p.split()) for p in inspect.cleandoc(doc).split("\n\n") if p.strip()]
    return "\n\n".join(paragraphs), paragraphs[0]


def add_command(app: typer.Typer, name: str, func: Callable) -> None:
    """Add ``func`` to ``app`` as the command ``name``, its help texts from its docstring."""
    text, short = help_texts(func.__doc__ or "")
    app.command(name, help=text, short_help=short)(func)


def fail(message: str, code: int = 2) -> None:
    """Print one line to stderr and exit."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code)


# the arguments `cody` was called with (cli/main.run sets them; sys.argv otherwise)
COMMAND_ARGS: list[str] | None = None


def exit_stopped(what: str, resume: bool = True) -> None:
    """A graceful stop: one line (what stopped where, and the exact command that continues it:
    the same one, with ``--resume`` where the command takes it) on stderr, and exit 75
    (EX_TEMPFAIL, which schedulers requeue on)."""
    import shlex

    from cody_tools.stopping import EX_TEMPFAIL, continue_command

    again = continue_command(COMMAND_ARGS) if resume else shlex.join(["cody", *(COMMAND_ARGS or sys.argv[1:])])
    typer.secho(f"{what}; continue with: {again}", err=True, fg=typer.colors.YELLOW)
    raise typer.Exit(EX_TEMPFAIL)


def _show_warning(message: Any, category: type, filename: str, lineno: int, file: Any = None,
                  line: str | None = None, *, default: Callable) -> None:
    """A CheckpointWarning as one line on stderr ('warning: ...'); any other warning as Python shows it."""
    if issubclass(category, CheckpointWarning):
        typer.secho(f"warning: {message}", err=True, fg=typer.colors.YELLOW)
    else:
        default(message, category, filename, lineno, file, line)


def handle_errors(func: Callable) -> Callable:
    """Turn library errors into one-line messages: usage errors exit 2, a NaN loss or a failed
    write (a full disk) exits 1; a CheckpointWarning (a file without a payload digest) is one
    line on stderr."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with warnings.catch_warnings():
                warnings.showwarning = functools.partial(_show_warning, default=warnings.showwarning)
                return func(*args, **kwargs)
        except USAGE_ERRORS as exc:
            fail(str(exc), 2)
        except (NonFiniteLossError, WriteFailedError) as exc:
            fail(str(exc), 1)
        except KeyboardInterrupt:
            from cody_tools.stopping import EX_ABORTED, continue_command

            fail(f"aborted at once (a second Ctrl-C): the previous snapshot is kept; continue with: "
                 f"{continue_command(COMMAND_ARGS)}", EX_ABORTED)

    return wrapper


_TYPES: dict[str, Any] = {"int": int, "float": float, "bool": bool, "str": str,
                          "str | None": Optional[str], "int | None": Optional[int],
                          "float | None": Optional[float], "bool | None": Optional[bool],
                          "list[str]": List[str]}


def _annotation(f: dataclasses.Field) -> Any:
    name = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    if f.metadata.get("comma_list") or f.metadata.get("parse"):
        return str
    if name not in _TYPES:
        raise TypeError(f"field {f.name}: type {name} has no command-line form")
    return _TYPES[name]


def _parameter(f: dataclasses.Field, default: Any, annotation: Any, help_text: str,
               panel: str | None = None) -> inspect.Parameter:
    """A typer parameter for one config field: an argument, an --option, or a --flag/--no-flag."""
    if f.metadata.get("argument"):
        info = typer.Argument(default, help=help_text, show_default=False)
    else:
        flags = ["--" + name.replace("_", "-") for name in (f.metadata.get("flag") or f.name).split("|")]
        decls = [f"{flags[0]}/--no-{flags[0][2:]}"] if annotation in (bool, Optional[bool]) else flags
        info = typer.Option(default, *decls, help=help_text, rich_help_panel=panel,
                            show_default=default is not None)
    return inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=info, annotation=annotation)


def _shown(f: dataclasses.Field) -> Any:
    """The default as the command line writes it (``a,b`` for lists given as text)."""
    default = field_default(f)
    if (f.metadata.get("comma_list") or f.metadata.get("parse")) and isinstance(default, list):
        return ",".join(str(x) for x in default)
    return default


def _from_text(f: dataclasses.Field, value: Any) -> Any:
    if not isinstance(value, str):
        return value
    if not value.strip() and not f.metadata.get("empty_ok"):
        raise UsageError(f"{flag_name(f)} is empty; give a value (see --help)")
    if f.metadata.get("parse"):
        return f.metadata["parse"](value)
    if f.metadata.get("comma_list"):
        return [x.strip() for x in value.split(",") if x.strip()]
    return value


def config_command(config_cls: type, train_options: tuple[str, ...] | None = None) -> Callable[[Callable], Callable]:
    """Make ``body(cfg)`` a command whose parameters are ``config_cls``'s fields.

    Each field's default and help come from its ``option(...)`` metadata, once; fields with
    ``cli=False`` stay Python-only; ``comma_list`` and ``parse`` fields take text. The command
    builds the config, calls its ``validate()`` when it has one, then ``body(cfg)``, with errors
    as one line. Parameters of ``body`` after ``cfg`` (how to print, not what to compute) are
    passed through. With ``train_options`` (the TrainConfig fields to leave out), every other
    TrainConfig field is an option too, collected into ``cfg.overrides`` when given.
    """
    fields = [f for f in dataclasses.fields(config_cls) if f.metadata.get("cli", True)]
    train_fields = [] if train_options is None else [
        f for f in dataclasses.fields(TrainConfig) if f.name not in train_options and f.metadata.get("cli", True)]

    def decorate(body: Callable) -> Callable:
        extras = list(inspect.signature(body).parameters.values())[1:]
        params = [_parameter(f, _shown(f), _annotation(f), f.metadata["help"]) for f in fields]
        params += [_parameter(f, None, Optional[_annotation(f)], f"{f.metadata['help']} (default: {field_default(f)})",
                              f"Training config: {f.metadata['group']}") for f in train_fields]

        @functools.wraps(body)
        def command(**kwargs: Any) -> Any:
            passed = {p.name: kwargs.pop(p.name) for p in extras}
            given = {f.name: kwargs.pop(f.name) for f in train_fields}
            values = {f.name: _from_text(f, kwargs[f.name]) for f in fields}
            if train_fields:
                values["overrides"] = {k: _from_text(f, given[k]) for f in train_fields
                                       if (k := f.name) in given and given[k] is not None}
            cfg = config_cls(**values)  # its validate checks each field's declared rule (options.py)
            if hasattr(cfg, "validate"):
                cfg.validate()
            return body(cfg, **passed)

        wrapped = handle_errors(command)
        wrapped.config_class = config_cls  # what the bad-values test walks (tests/test_bad_values.py)
        wrapped.train_fields = tuple(f.name for f in train_fields)
        params += [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in extras]
        wrapped.__signature__ = inspect.Signature(params)
        wrapped.__annotations__ = {p.name: p.annotation for p in params}
        return wrapped

    return decorate
