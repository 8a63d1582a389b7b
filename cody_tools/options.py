"""Config fields that document themselves: one default and one help text, used by the CLI too.

``option(default, help)`` is a dataclass field whose metadata the command line reads
(``cli/common.py``: ``config_command``), so a command's options, defaults and help are written
once, in its config dataclass.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable


def option(default: Any, help: str, *, group: str = "", argument: bool = False, flag: str = "",
           comma_list: bool = False, parse: Callable[[str], Any] | None = None, cli: bool = True) -> Any:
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
    """
    meta = {"help": help, "group": group, "argument": argument, "flag": flag,
            "comma_list": comma_list, "parse": parse, "cli": cli}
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
