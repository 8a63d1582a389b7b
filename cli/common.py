"""Helpers shared by the commands: error mapping and config options built from dataclasses."""

from __future__ import annotations

import dataclasses
import functools
import inspect
from typing import Any, Callable, Optional

import typer

from cody_tools.errors import CheckpointError, NonFiniteLossError, UsageError

USAGE_ERRORS = (UsageError, CheckpointError)  # UnknownTaskError is a UsageError


def fail(message: str, code: int = 2) -> None:
    """Print one line to stderr and exit."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code)


def handle_errors(func: Callable) -> Callable:
    """Turn library errors into one-line messages: usage errors exit 2, a NaN loss exits 1."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except USAGE_ERRORS as exc:
            fail(str(exc), 2)
        except NonFiniteLossError as exc:
            fail(str(exc), 1)
        except KeyboardInterrupt:
            fail("interrupted; continue the run with the same command and --resume", 130)

    return wrapper


def with_config_options(config_cls: type, skip: tuple[str, ...]) -> Callable[[Callable], Callable]:
    """Add one ``--field-name`` option per dataclass field (help from its metadata).

    The decorated function receives the extra options in ``**overrides`` (None when not given).
    """
    fields = [f for f in dataclasses.fields(config_cls) if f.name not in skip]

    def decorate(func: Callable) -> Callable:
        sig = inspect.signature(func)
        params = [p for p in sig.parameters.values() if p.kind != inspect.Parameter.VAR_KEYWORD]
        annotations = dict(func.__annotations__)
        for f in fields:
            ftype = {"int": int, "float": float, "bool": bool, "str": str}[f.type if isinstance(f.type, str) else f.type.__name__]
            flag = "--" + f.name.replace("_", "-")
            decls = [f"{flag}/--no-{flag[2:]}"] if ftype is bool else [flag]
            option = typer.Option(None, *decls, help=f"{f.metadata['help']} (default: {f.default})",
                                  rich_help_panel=f"Config: {f.metadata['group']}", show_default=False)
            params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=option,
                                            annotation=Optional[ftype]))
            annotations[f.name] = Optional[ftype]
        names = {f.name for f in fields}

        @functools.wraps(func)
        def wrapper(**kwargs: Any) -> Any:
            overrides = {k: kwargs.pop(k) for k in list(kwargs) if k in names}
            return func(**kwargs, **overrides)

        wrapper.__signature__ = sig.replace(parameters=params)
        wrapper.__annotations__ = annotations
        return wrapper

    return decorate
