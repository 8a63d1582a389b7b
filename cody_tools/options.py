"""Config fields that document themselves: one default and one help text, used by the CLI too.

``option(default, help)`` is a dataclass field whose metadata the command line reads
(``cli/common.py``: ``config_command``), so a command's options, defaults and help are written
once, in its config dataclass. ``check_fields`` checks each field's declared type (for Python
callers: the command line converts its text first) and its rule.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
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
    """The option as the command line writes it: ``--batch-size`` (an argument, or a field the
    command line does not set: its field name)."""
    if f.metadata.get("argument") or not f.metadata.get("cli", True):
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


# what each declared type takes (an int is a number too; a bool is neither: see _fits)
_TYPES: dict[str, tuple[type, ...]] = {"int": (int,), "float": (int, float), "bool": (bool,), "str": (str,),
                                       "dict": (dict,)}
_NAMES = {"int": "a whole number (int)", "float": "a number (int or float)", "bool": "True or False (a bool)",
          "str": "a string", "dict": "a dict"}
_PLURALS = {"int": "whole numbers (int)", "float": "numbers", "bool": "bools", "str": "strings", "dict": "dicts"}


def _declared(f: dataclasses.Field) -> list[str]:
    """The alternatives of a field's declared type: ``int | None`` -> ``["int", "None"]``."""
    text = f.type if isinstance(f.type, str) else (
        f.type.__name__ if isinstance(f.type, type) else str(f.type).replace("typing.", ""))
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text + "|"):
        depth += (ch == "[") - (ch == "]")
        if ch == "|" and depth == 0:
            parts.append(text[start:i].strip())
            start = i + 1
    return parts


def _fits(kinds: list[str], value: Any) -> bool | None:
    """Whether ``value`` is one of the declared ``kinds``; None for a kind this does not know
    (left unchecked). ``bool`` is not an int here, though Python makes it one."""
    for kind in kinds:
        base, _, inner = kind.partition("[")
        if kind == "Any" or (kind == "None" and value is None):
            return True
        if base == "list" and inner:
            if isinstance(value, list) and all(_fits([inner[:-1]], v) is not False for v in value):
                return True
        elif base in _TYPES:
            if isinstance(value, _TYPES[base]) and not (isinstance(value, bool) and base != "bool"):
                return True
        elif kind != "None":
            return None
    return False


def _kinds_text(kinds: list[str]) -> str:
    words = []
    for kind in kinds:
        base, _, inner = kind.partition("[")
        if base == "list" and inner:
            words.append("a list of " + _PLURALS.get(inner[:-1], inner[:-1]))
        elif kind != "None":
            words.append(_NAMES.get(base, base))
    return " or ".join(words) + (" or None" if "None" in kinds else "")


def check_type(f: dataclasses.Field, value: Any) -> None:
    """Raise UsageError, one line naming the option, when ``value`` is not of the field's declared
    type (``int``, ``float``, ``bool``, ``str``, ``dict``, ``list[...]``, each ``| None``).

    A bool is not an int, an int is a float; ``X | None`` takes None; ``list[str]`` wants a list
    of str. The command line converts its text before this (typer), so it is for Python callers.
    """
    kinds = _declared(f)
    if _fits(kinds, value) is not False:
        return
    what = type(value).__name__
    if isinstance(value, list) and kinds[0].startswith("list["):
        wrong = [v for v in value if _fits([kinds[0][5:-1]], v) is False]
        what = f"{wrong[0]!r} is {type(wrong[0]).__name__}"
    hint = "; give str(path)" if isinstance(value, os.PathLike) and f.metadata.get("path") else ""
    raise UsageError(f"{flag_name(f)} must be {_kinds_text(kinds)}, got {value!r} ({what}){hint}")


def check_value(f: dataclasses.Field, value: Any) -> None:
    """Raise UsageError, one line naming the option, when ``value`` is not of the field's declared
    type (``check_type``) or breaks its rule.

    ``None`` (an optional option not given) passes the rule; a list is checked element by element.
    """
    check_type(f, value)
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
