"""Exceptions of cody_tools; the CLI maps each to a one-line message."""

from __future__ import annotations


class UsageError(ValueError):
    """Bad user input: an unknown name, an out-of-range value, a clash with an existing run."""


class UnknownTaskError(UsageError):
    """A task name that is neither a task nor an alias (``envs.get_task``)."""


class CheckpointError(ValueError):
    """A file is missing, is not a cody checkpoint, is too new, or holds pickled objects."""


class CheckpointWarning(UserWarning):
    """A file that loads but cannot be fully checked (one written before payload digests existed)."""


class NonFiniteLossError(RuntimeError):
    """A training loss became NaN or infinite."""

    def __init__(self, loss: str, step: int) -> None:
        super().__init__(f"loss '{loss}' became non-finite at environment step {step}; "
                         "the run stopped and the last checkpoint was kept")
        self.loss = loss
        self.step = step


class WriteFailedError(RuntimeError):
    """A file could not be written (a full disk, a file-size limit): the run stopped, the previous files kept."""


class RunLockedError(UsageError):
    """A run folder another live process is writing."""
