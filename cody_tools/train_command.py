"""The options of ``train.run_train`` (and `cody train`), torch-free so the command line reads
them without importing the training loop."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from . import runs
from .config import PRESETS, RESUMABLE_FIELDS, TrainConfig
from .options import RULES, check_fields, check_given, field_default, option
from .stopping import TIME_LIMIT_HELP, parse_duration

_TRAIN_FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig)}


def _given_only(name: str, note: str = "") -> Any:
    """A TrainConfig field as a `cody train` option that stays None unless given (so a resumed
    run keeps what it was started with), its help and default TrainConfig's."""
    f = _TRAIN_FIELDS[name]
    default = "the preset's" if name == "steps" else field_default(f)
    extra = f"; {note}" if note else ""
    resume = "changes the run's" if name in RESUMABLE_FIELDS else "must be the run's"
    rule = {k: f.metadata[k] for k in RULES}
    return option(None, f"{f.metadata['help']} (default: {default}{extra}; with --resume: {resume})", **rule)


@dataclass
class TrainCommand:
    """Options of ``run_train`` (and `cody train`); every other TrainConfig field goes in ``overrides``."""

    task: str | None = _given_only("task")
    method: str | None = _given_only("method", "docs/training.md, Methods")
    seed: int | None = _given_only("seed")
    steps: int | None = _given_only("steps")
    preset: str = option("paper", f"One of {', '.join(PRESETS)} (paper: the paper's budget; cpu: about an hour on "
                         "2 CPU cores; smoke: minutes); ignored with --resume.", choices=lambda: PRESETS)
    run_dir: str | None = option(None, "Run folder (default: checkpoints/<task>-<method>-seed<N>).", path="out")
    device: str | None = _given_only("device")
    resume: bool = option(False, "Continue an interrupted run from its snapshot, with the config it was started "
                          "with (options given must agree, except --steps and --device).")
    force: bool = option(False, "Replace an existing run folder.")
    time_limit: str | None = option(None, TIME_LIMIT_HELP, check=lambda t: parse_duration(t))
    overrides: dict = option({}, "The other TrainConfig fields given (the CLI's config options).", cli=False)

    def given(self) -> dict[str, Any]:
        """Every TrainConfig field given, by name."""
        named = dict(task=self.task, method=self.method, seed=self.seed, steps=self.steps, device=self.device)
        return {k: v for k, v in {**named, **(self.overrides or {})}.items() if v is not None}

    def validate(self) -> None:
        """Raise UsageError on a value of the wrong type or outside its field's range, or on both
        --resume and --force (``run_train`` checks the rest: the config as a whole)."""
        check_fields(self)
        check_given(TrainConfig, self.overrides or {})
        runs.check_flags(self.resume, self.force)
