"""A progress bar for long jobs: env steps, steps per second, last evaluation return."""

from __future__ import annotations

import time
from types import TracebackType

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn


class StepProgress:
    """Context manager around a rich progress bar; does nothing when disabled.

    ``training`` adds steps per second and the last evaluation return to the bar.
    """

    def __init__(self, total: int, start: int = 0, description: str = "train", enabled: bool = True,
                 training: bool = True) -> None:
        self.enabled = enabled
        self._t0, self._s0 = time.perf_counter(), start
        extra = [TextColumn("{task.fields[rate]} steps/s"), TextColumn("eval {task.fields[ret]}")] if training else []
        self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                             *extra, TimeRemainingColumn(), transient=False) if enabled else None
        self._task = None
        self._total, self._start, self._description = total, start, description

    def __enter__(self) -> "StepProgress":
        if self._bar is not None:
            self._bar.start()
            self._task = self._bar.add_task(self._description, total=self._total,
                                            completed=self._start, rate="-", ret="-")
        return self

    def update(self, step: int, eval_return: float | None = None) -> None:
        if self._bar is None:
            return
        dt = max(time.perf_counter() - self._t0, 1e-9)
        fields = {"rate": f"{(step - self._s0) / dt:.0f}"}
        if eval_return is not None:
            fields["ret"] = f"{eval_return:.1f}"
        self._bar.update(self._task, completed=min(step, self._total), **fields)

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.stop()
