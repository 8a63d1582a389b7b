"""The options of ``report.make_report`` (and `cody report`), light so the command line reads
them without importing numpy, matplotlib or the statistics."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .errors import UsageError
from .options import check_fields, option


def parse_steps(text: str) -> list[int]:
    """'100000,500000' -> [100000, 500000]."""
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UsageError(f"--at '{text}' is not a comma-separated list of env steps") from None


@dataclass
class ReportConfig:
    """Options of ``make_report`` (and `cody report`)."""

    root: str = option(..., "Folder to search for run folders (config.json + eval.csv).", argument=True,
                       path="in")
    at: list[int] = option([100_000, 500_000], "Comma-separated env steps of the table.", parse=parse_steps, low=1)
    out: str | None = option(None, "Output folder (default: ROOT/report).", path="out")
    paper: bool = option(True, "Show the paper's numbers beside ours.")
    paper_range: bool = option(False, "Curves on the paper's y axis, [0, 1000] (default: fit the data).")
    markov: str | None = option(None, "markov.json of the source task (cody markov): also write conjecture.md/.csv/.png, "
                                      "frozen encoders' transfer return at the last --at step against their Markov measures.",
                                path="in")

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        check_fields(self)  # each option's declared rule (options.py)
        if not Path(self.root).is_dir():
            raise UsageError(f"{self.root} is not a folder")
        if not self.at:
            raise UsageError("--at needs at least one env step, e.g. --at 100000")
        if self.markov is not None and not Path(self.markov).is_file():
            raise UsageError(f"--markov {self.markov} is not a file (give the markov.json that cody markov wrote)")
