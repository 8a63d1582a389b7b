"""A graceful stop: on a time limit, SIGTERM, SIGUSR1 or a first Ctrl-C, a run finishes the agent
step it is in, writes a snapshot at once and exits with ``EX_TEMPFAIL`` (75), the code cluster
schedulers are configured to requeue on. A second Ctrl-C aborts at once, keeping the previous
snapshot.

A :class:`StopRequest` is made once per command, at its start (a time limit counts from there),
and handed to every run the command trains. It holds no training state; the loop asks
:meth:`StopRequest.due` after each agent step.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any, Callable

from .errors import UsageError

# sysexits.h: a temporary failure, retry later (Slurm's --requeue and most schedulers' retry rules)
EX_TEMPFAIL = 75
# 128 + SIGINT: the shell's code for a run aborted by Ctrl-C
EX_ABORTED = 130
# the seconds a snapshot is assumed to take before one was measured in this process or recorded
# by the run (a snapshot holds the agent and the episode in progress, not the replay)
FIRST_SNAPSHOT_S = 2.0
# the measured snapshot time is multiplied by this to leave room for a slower disk at the end
SNAPSHOT_MARGIN = 1.5
# the signals that ask for a graceful stop (SIGINT only when it is not ignored: `nohup ... &`)
STOP_SIGNALS = ("SIGTERM", "SIGUSR1", "SIGINT")

# the help text of every command's --time-limit
TIME_LIMIT_HELP = ("Stop gracefully before this much wall time has passed since the command started "
                   "(2h45m, 90m, 3600s): the run finishes its agent step, writes a snapshot and exits with "
                   "75, the command to continue it printed. It stops early by its slowest recent agent step "
                   f"plus {SNAPSHOT_MARGIN}x its last snapshot's measured time ({FIRST_SNAPSHOT_S:.0f} s before "
                   "one was measured), and before an evaluation that would not fit. SIGTERM, SIGUSR1 and a "
                   "first Ctrl-C stop it the same way; a second Ctrl-C aborts at once.")

_UNITS = {"h": 3600.0, "m": 60.0, "s": 1.0}
_DURATION = re.compile(r"(?:(\d+(?:\.\d+)?)h)?(?:(\d+(?:\.\d+)?)m)?(?:(\d+(?:\.\d+)?)s)?")


def parse_duration(text: str, name: str = "--time-limit") -> float:
    """Seconds in ``text``: ``2h45m``, ``90m``, ``3600s``, ``1h30m15s`` or a bare number of seconds.

    Raises:
        UsageError: a text that is none of these, or a duration of zero.
    """
    t = str(text).strip().lower()
    match = _DURATION.fullmatch(t)
    seconds = float(t) if re.fullmatch(r"\d+(?:\.\d+)?", t) else None
    if seconds is None and match and any(match.groups()):
        seconds = sum(float(v) * _UNITS[u] for v, u in zip(match.groups(), "hms") if v)
    if seconds is None or seconds <= 0:
        raise UsageError(f"{name} '{text}' is not a duration; use hours, minutes and seconds like 2h45m, "
                         "90m or 3600s (more than 0)")
    return seconds


def format_duration(seconds: float) -> str:
    """``2h45m``, ``90s``: the shortest text ``parse_duration`` reads back to whole seconds."""
    s = max(int(round(seconds)), 1)
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return "".join(f"{v}{u}" for v, u in ((h, "h"), (m, "m"), (sec, "s")) if v) or "1s"


class StopRequest:
    """When a run should stop early: a signal came, a stop file appeared, or its time is nearly up.

    Args:
        time_limit: seconds the command may run, counted from ``start``; None for no limit.
        start: ``time.time()`` at the command's start (default: now).
        stop_file: a file whose appearance asks for a stop (a sweep's runs in other processes).
        deadline: an absolute ``time.time()`` instead of ``time_limit`` (a sweep gives its runs
            the sweep's own deadline).

    The time limit keeps room for the last snapshot: a run stops once the time left is less than
    its slowest recent agent step plus ``SNAPSHOT_MARGIN`` times its last snapshot's measured
    time (``FIRST_SNAPSHOT_S`` before any was measured, or the time the run folder recorded).
    """

    def __init__(self, time_limit: float | None = None, *, start: float | None = None,
                 stop_file: str | os.PathLike | None = None, deadline: float | None = None) -> None:
        self.start = time.time() if start is None else start
        self.time_limit = time_limit
        self.deadline = deadline if deadline is not None else (
            None if time_limit is None else self.start + time_limit)
        self.stop_file = Path(stop_file) if stop_file is not None else None
        self.reason: str | None = None
        self.snapshot_s = FIRST_SNAPSHOT_S
        self._step_s = 0.0
        self._saved: dict[int, Any] = {}
        self._depth = 0
        self._interrupts = 0
        self.say: Callable[[str], None] = lambda msg: print(msg, file=sys.stderr, flush=True)

    # --- what the loop asks -----------------------------------------------------------------
    def reserve(self) -> float:
        """Seconds kept free before the deadline: the next agent step and the last snapshot."""
        return self._step_s + SNAPSHOT_MARGIN * self.snapshot_s

    def due(self, upcoming_s: float = 0.0) -> bool:
        """Whether the run should stop now, before work of about ``upcoming_s`` seconds."""
        if self.reason is None and self.stop_file is not None and self.stop_file.exists():
            self.reason = f"stop file {self.stop_file}"
        if self.reason is None and self.deadline is not None:
            if time.time() + upcoming_s + self.reserve() >= self.deadline:
                self.reason = (f"time limit {format_duration(self.time_limit)}" if self.time_limit is not None else
                               "deadline " + time.strftime("%H:%M:%S UTC", time.gmtime(self.deadline)))
        return self.reason is not None

    def note_step(self, seconds: float) -> None:
        """An agent step took ``seconds``: the reserve covers the slowest recent one."""
        self._step_s = max(seconds, 0.9 * self._step_s)

    def note_snapshot(self, seconds: float) -> None:
        """A snapshot took ``seconds`` to write."""
        self.snapshot_s = seconds

    def check_limit(self, recorded_snapshot_s: float | None = None) -> None:
        """Refuse a time limit that leaves no room for a snapshot (``recorded_snapshot_s``: the
        time the run's last snapshot took, where the folder recorded one).

        Raises:
            UsageError: the limit is shorter than the snapshot it must leave room for.
        """
        measured = recorded_snapshot_s is not None
        if measured:
            self.snapshot_s = max(self.snapshot_s, float(recorded_snapshot_s))
        if self.time_limit is not None and self.time_limit <= SNAPSHOT_MARGIN * self.snapshot_s:
            took = (f"took {self.snapshot_s:.1f} s to write last time" if measured else
                    f"is reckoned at {self.snapshot_s:.0f} s before one was measured")
            raise UsageError(f"--time-limit {format_duration(self.time_limit)} leaves no room for the final "
                             f"snapshot, which {took}; give more than {SNAPSHOT_MARGIN * self.snapshot_s:.0f} s")

    # --- signals ------------------------------------------------------------------------------
    def request(self, reason: str) -> None:
        """Ask for a stop (what a signal handler does)."""
        if self.reason is None:
            self.reason = reason

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if signum == signal.SIGINT:
            self._interrupts += 1
            if self._interrupts > 1:
                raise KeyboardInterrupt  # the second Ctrl-C: abort at once
        if self.reason is None:
            extra = " (Ctrl-C again to abort at once, keeping the previous snapshot)" if name == "SIGINT" else ""
            self.say(f"{name}: stopping after this agent step and writing a snapshot{extra}")
        self.request(name)

    def __enter__(self) -> StopRequest:
        """Install the handlers (main thread only: elsewhere Python cannot, and the stop file serves);
        entering again (a command's runs, each in turn) keeps the handlers already installed."""
        self._depth += 1
        if self._depth > 1 or threading.current_thread() is not threading.main_thread():
            return self
        for name in STOP_SIGNALS:
            signum = getattr(signal, name, None)
            if signum is None:
                continue
            current = signal.getsignal(signum)
            if signum == signal.SIGINT and current is signal.SIG_IGN:
                continue  # started in the background with SIGINT ignored: keep it so
            self._saved[signum] = current
            signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        if self._depth:
            return
        for signum, handler in self._saved.items():
            signal.signal(signum, handler)
        self._saved.clear()


def continue_command(argv: list[str] | None = None, program: str = "cody") -> str:
    """The command line that continues a stopped command: its own arguments, ``--force`` dropped
    and ``--resume`` added (a resume keeps every option that must agree, and the time limit)."""
    import shlex

    args = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--force"]
    if "--resume" not in args:
        args.append("--resume")
    return shlex.join([program, *args])
