"""The package version, in a module of its own so that any module may import it."""

from __future__ import annotations

import subprocess
from pathlib import Path

__version__ = "0.2.0"


def source_commit() -> dict[str, str | bool | None]:
    """The git commit this package runs from, and whether tracked files differ from it.

    ``{"commit": None, "modified": None}`` outside the project's own checkout (an installed
    wheel, or a checkout of another project that holds the package) or without git: a run
    folder then records the version alone.
    """
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "-C", str(here), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")  # the project's own checkout, not one it is installed inside
    commit = git("rev-parse", "HEAD") if top and Path(top).resolve() == here.parent else None
    if commit is None:
        return {"commit": None, "modified": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "modified": None if status is None else bool(status)}
