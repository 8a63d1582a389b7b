"""Public names of a package imported when first used (PEP 562 ``__getattr__``), so importing the
package, or a light module of it, never imports the heavy ones (torch, scipy)."""

from __future__ import annotations

import importlib
from typing import Any, Callable


def lazy_names(namespace: dict[str, Any], homes: dict[str, str]) -> tuple[Callable[[str], Any],
                                                                         Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for the package whose ``globals()`` is ``namespace`` and
    whose public names live in the modules ``homes`` names (name -> module, relative to it).

    A name is imported from its module on first use, then kept in the package's namespace.
    """
    package = namespace["__name__"]

    def __getattr__(name: str) -> Any:
        if name not in homes:
            raise AttributeError(f"module '{package}' has no attribute '{name}'")
        value = getattr(importlib.import_module(f".{homes[name]}", package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted({*namespace, *homes})

    return __getattr__, __dir__
