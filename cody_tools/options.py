"""Config fields that document themselves: one default and one help text, used by the CLI too.

``option(default, help)`` is a dataclass field whose metadata the command line reads
(``cli/common.py``: ``config_command``), so a command's options, defaults and help are written
once, in its config dataclass.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from pathlib import Path
from typing import Any, Callable, Iterable

from .errors import UsageError


def option(default: Any, help: str, *, group: str = "", argument: bool = False, flag: str = "",
           comma_list: bool = False, parse: Callable[[str], Any] | None = None, cli: bool = True,
           low: float | None = None, high: float | None = None, above: float | None = None,
           choices: Callable[[], Iterable[str]] | None = None, check: Callable[[Any], Any] | None = None,
           path: str = "", empty_ok: bool = False) -> Any:
    """A dataclass field with CLI metadata.

    Args:
        default: the default value (lists are copied per instance); ``...`` for a required field.
        help: the one help text, shown by ``--help``.
        group: a heading for the option in ``--help`` (TrainConfig's groups).
        argument: a positional argument instead of an ``--option``.
        flag: the option's name when it differs from the field's (``color`` for ``coloring``);
            ``a|b`` gives it two names, the first shown first.
        comma_list: a ``list[str]`` field given on the command line as ``a,b,c``.
        parse: the command line gives a string that this turns into the field's value
            (e.g. seeds ``1-5``); it raises UsageError for a bad one.
        cli: False keeps the field out of the command line (Python callers only).
        low: the smallest value allowed (numbers, and each element of a list of numbers).
        high: the largest value allowed.
        above: values must be greater than this (a learning rate: ``above=0``).
        choices: the names allowed (a function, so registries are read when checked).
        check: a function that raises UsageError for a bad value (names a rule that no range or
            list of choices says, e.g. ``cuda:N`` devices).
        path: ``in`` for a file or folder that must exist; ``out`` for one that will be made (its
            nearest existing parent must be a folder).
        empty_ok: an empty string is a value of its own (``encoder_init=""``: random init);
            otherwise an empty text is refused.
    """
    meta = {"help": help, "group": group, "argument": argument, "flag": flag,
            "comma_list": comma_list, "parse": parse, "cli": cli, "low": low, "high": high,
            "above": above, "choices": choices, "check": check, "path": path, "empty_ok": empty_ok}
    if default is ...:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def field_default(f: dataclasses.Field) -> Any:
    """A field's default value (``...`` when it has none)."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return ...


SEED = {"low": 0, "high": 2**32 - 1}  # the range numpy and torch seeds take

# the metadata keys that say which values a field allows (copied with a field into another config)
RULES = ("low", "high", "above", "choices", "check", "path", "empty_ok")


def flag_name(f: dataclasses.Field) -> str:
    """The option as the command line writes it: ``--batch-size`` (an argument: its field name)."""
    if f.metadata.get("argument"):
        return f.name
    return "--" + (f.metadata.get("flag") or f.name).split("|")[0].replace("_", "-")


def allowed(f: dataclasses.Field) -> str:
    """What ``check_value`` lets through, in words (empty when the field declares no rule)."""
    m = f.metadata
    if m.get("choices"):
        return "one of " + ", ".join(m["choices"]())

    def g(x: float) -> str:
        return str(int(x)) if float(x).is_integer() else f"{x:g}"

    low, high, above = m.get("low"), m.get("high"), m.get("above")
    if above is not None:
        return f"greater than {g(above)}" + (f" and at most {g(high)}" if high is not None else "")
    if low is not None and high is not None:
        return f"from {g(low)} to {g(high)}"
    if low is not None:
        return f"at least {g(low)}"
    if high is not None:
        return f"at most {g(high)}"
    return ""


def _bad(f: dataclasses.Field, value: Any) -> bool:
    m = f.metadata
    if isinstance(value, bool):
        return False
    if isinstance(value, str):
        if m.get("choices"):
            return value not in set(m["choices"]())
        return not value.strip() and not m.get("empty_ok")
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            return True
        low, high, above = m.get("low"), m.get("high"), m.get("above")
        return ((low is not None and value < low) or (high is not None and value > high)
                or (above is not None and value <= above))
    return False


def check_value(f: dataclasses.Field, value: Any) -> None:
    """Raise UsageError, one line naming the option, when ``value`` breaks the field's rule.

    ``None`` (an optional option not given) passes; a list is checked element by element.
    """
    values = value if isinstance(value, (list, tuple)) else [value]
    for v in values:
        if v is None:
            continue
        if _bad(f, v):
            rule = allowed(f) or ("a finite number" if isinstance(v, float) else "not empty")
            raise UsageError(f"{flag_name(f)} must be {rule}, got {v!r}{_suggestion(f, v)}")
        if f.metadata.get("path") and isinstance(v, str):
            _check_path(f, v)
        if f.metadata.get("check"):
            f.metadata["check"](v)


def _check_path(f: dataclasses.Field, value: str) -> None:
    if not value and f.metadata.get("empty_ok"):
        return
    path = Path(value).expanduser()
    if f.metadata["path"] == "in" and not path.exists():
        raise UsageError(f"{flag_name(f)}: no such file or folder: '{value}'")
    if f.metadata["path"] == "out":
        parent = next(p for p in [path, *path.parents] if p.exists() or p == Path(p.anchor or "."))
        if parent.exists() and not parent.is_dir() and parent != path:
            raise UsageError(f"{flag_name(f)}: cannot make '{value}': '{parent}' is a file, not a folder")


def _suggestion(f: dataclasses.Field, value: Any) -> str:
    if not (isinstance(value, str) and value and f.metadata.get("choices")):
        return ""
    close = difflib.get_close_matches(value, list(f.metadata["choices"]()), n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


def check_fields(obj: Any, names: Iterable[str] | None = None) -> None:
    """``check_value`` on each field of the dataclass instance ``obj`` (or those in ``names``)."""
    wanted = None if names is None else set(names)
    for f in dataclasses.fields(obj):
        if wanted is None or f.name in wanted:
            check_value(f, getattr(obj, f.name))


def check_given(cls: type, values: dict[str, Any]) -> None:
    """``check_value`` on the given values of ``cls``'s fields (a dict of field name to value)."""
    for f in dataclasses.fields(cls):
        if f.name in values:
            check_value(f, values[f.name])
