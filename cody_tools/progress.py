"""Progress of long jobs: env steps, steps per second, last evaluation return.

On a terminal this is a rich progress bar. Where stderr is not a terminal (``nohup``, a Slurm
log, a Ray worker) a bar cannot redraw, so a plain line is printed instead every
``log_every_s`` seconds, on each new evaluation return and at the end.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType
from typing import TextIO

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn


def _duration(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class StepProgress:
    """Context manager around a progress display; does nothing when disabled.

    Args:
        total: steps of the whole job.
        start: steps already done (a resumed run).
        description: label of the bar or line.
        enabled: show anything at all.
        training: add steps per second and the last evaluation return.
        stream: where plain lines go when it is not a terminal (default: stderr).
        log_every_s: seconds between plain lines.
    """

    def __init__(self, total: int, start: int = 0, description: str = "train", enabled: bool = True,
                 training: bool = True, stream: TextIO | None = None, log_every_s: float = 60.0) -> None:
        self.enabled = enabled
        self._t0, self._s0 = time.perf_counter(), start
        self._total, self._description = total, description
        self._training = training
        self._stream = stream if stream is not None else sys.stderr
        self._plain = enabled and not self._stream.isatty()
        self._log_every, self._last_line = log_every_s, self._t0
        self._step, self._ret, self._logged_ret, self._logged_step = start, None, None, None
        self._bar = None
        if enabled and not self._plain:
            extra = [TextColumn("{task.fields[rate]} steps/s"), TextColumn("eval {task.fields[ret]}")] if training else []
            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 *extra, TimeRemainingColumn(), transient=False,
                                 console=Console(file=self._stream))
        self._task = None

    def __enter__(self) -> "StepProgress":
        if self._bar is not None:
            self._bar.start()
            self._task = self._bar.add_task(self._description, total=self._total,
                                            completed=self._s0, rate="-", ret="-")
        return self

    def _rate(self) -> float:
        return (self._step - self._s0) / max(time.perf_counter() - self._t0, 1e-9)

    def line(self) -> str:
        """The plain progress line: steps done, rate, last eval return, elapsed and remaining time."""
        # too few steps for a rate: the first evaluation dominates the elapsed time
        rate = self._rate() if self._step - self._s0 >= 0.02 * self._total else 0.0
        parts = [f"{self._description}: {min(self._step, self._total)}/{self._total}"]
        if self._training:
            parts.append(f"{rate:.1f} steps/s" if rate else "- steps/s")
            parts.append(f"eval {self._ret:.1f}" if self._ret is not None else "eval -")
        parts.append(f"elapsed {_duration(time.perf_counter() - self._t0)}")
        if rate and self._step < self._total:
            parts.append(f"left {_duration((self._total - self._step) / rate)}")
        return ", ".join(parts)

    def _print_line(self) -> None:
        print(self.line(), file=self._stream, flush=True)
        self._last_line, self._logged_ret, self._logged_step = time.perf_counter(), self._ret, self._step

    def note(self, text: str) -> None:
        """Print one line for the person watching: above a live bar, else a plain line.

        Said even when the display is disabled: a note is not progress.
        """
        if self._bar is not None and self._task is not None:
            self._bar.console.print(text, markup=False, highlight=False, soft_wrap=True)
        else:
            print(text, file=self._stream, flush=True)

    def update(self, step: int, eval_return: float | None = None, total: int | None = None) -> None:
        """Steps done so far, the latest evaluation return, and the job's total where the work
        itself knows it better than the caller did."""
        if not self.enabled:
            return
        if total is not None and total != self._total:
            self._total = total
            if self._bar is not None and self._task is not None:
                self._bar.update(self._task, total=total)
        self._step = step
        if eval_return is not None:
            self._ret = eval_return
        if self._plain:
            new_eval = eval_return is not None and eval_return != self._logged_ret
            if new_eval or time.perf_counter() - self._last_line >= self._log_every:
                self._print_line()
            return
        fields = {"rate": f"{self._rate():.0f}"}
        if eval_return is not None:
            fields["ret"] = f"{eval_return:.1f}"
        self._bar.update(self._task, completed=min(step, self._total), **fields)

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.stop()
        elif self._plain and exc_type is None and self._logged_step != self._step:
            self._print_line()
