"""The options of ``markov_run.run_markov`` (and `cody markov`), free of torch and numpy so the
command line reads them without importing the measurement or the rollout code."""

from __future__ import annotations

from dataclasses import dataclass

from ..codebase_options import codebase_options_option, step_option, task_option
from ..errors import UsageError
from ..options import SEED, check_fields, option
from .rollout_options import check_policy, default_workers

HISTORIES = (1, 2, 4)   # past steps of the history regressors by default (markov.measure's too)
PAIRS = ("first", "all")
TRIM = 0.05       # share of episodes a mean figure drops at each end by default (docs/metrics.md, "Intervals")
MAX_TRIM = 0.25


def _models() -> tuple[str, ...]:
    from .regress import MODELS  # read when a value is checked (regress imports numpy)

    return MODELS


def parse_histories(text: str) -> list[int]:
    """``1,2,4`` -> [1, 2, 4]; UsageError naming the bad item."""
    out = []
    for item in (x.strip() for x in str(text).split(",")):
        if not item.lstrip("-").isdigit():
            raise UsageError(f"--history {text}: '{item}' is not a whole number; give e.g. 1,2,4")
        out.append(int(item))
    return out


@dataclass
class MarkovConfig:
    """Options of ``run_markov`` (and `cody markov`)."""

    checkpoints: list[str] = option(..., "encoder.pt files (or run folders); one task or several.", argument=True,
                                    path="in")
    episodes: int = option(50, "Episodes to roll out; each is held out once (3 folds, each measured with "
                           "regressors fitted on the other two). 50 give 95% intervals that cover at least 93% "
                           "of the time on the values measured in docs/metrics.md; below 20 there are none. A "
                           "cartpole episode takes about 5 s on 2 CPU cores, a walker one about 20 s.",
                           low=3, high=10_000)
    history: list[int] = option(list(HISTORIES), "Past steps the history regressors see, comma-separated; "
                                "each gives a history gain, the self-prediction columns use the longest.",
                                parse=parse_histories, low=1)
    model: str = option("mlp", "Regressor: mlp (2 x 128 ReLU, early stopping on held-out episodes; ranks "
                        "encoders by the information they miss, docs/metrics.md 'Validation on a pixel encoder') "
                        "or ridge (linear, a penalty per target by grouped CV; several times cheaper, but on pixel "
                        "encoders its history gain is mostly its own misfit of the dynamics, about 0.07 on "
                        "cartpole's true state, so it cannot see a missing velocity). Probes are ridge.",
                        choices=_models)
    trim: float = option(TRIM, "Share of episodes that the figures which are means over episodes (next-state "
                         "error, explained, history gains) drop at each end: their trimmed mean and its "
                         "Tukey-McLaughlin interval, which covers where the plain mean's cannot (a few episodes "
                         "far off; docs/metrics.md, Intervals). 0: the plain mean and its t interval.",
                         low=0, high=MAX_TRIM)
    splits: int = option(1, "Partitions of the episodes into 3 folds to repeat the measurement on (seeds "
                         "seed..seed+N-1; each costs one fit per fold): the figures are their mean, the sd their "
                         "spread; the interval is over episodes.", low=1, high=100)
    pairs: str = option("first", "Paired differences: first (the first checkpoint minus each other one) or all "
                        "(every earlier minus every later one).", choices=lambda: PAIRS)
    policy: str | None = option(None, "What acts in the rollouts: random, trained (the first checkpoint's "
                                "policy.pt), or a policy.pt / run folder. Default: random when several "
                                "checkpoints are compared (no compared encoder drives the actions), the "
                                "checkpoint's own policy when it is alone.", check=check_policy)
    seed: int = option(0, "Seed of rollouts, folds and the MLP.", **SEED)
    workers: int = option(default_workers(), "Worker processes that roll out episodes (default: the cores "
                          "available); the rollouts are the same for any count.", low=1, high=256)
    out: str | None = option(None, "Output folder (default: <first run folder>/analysis).", path="out")
    task: str | None = task_option()
    step: int | None = step_option()
    codebase_options: str | None = codebase_options_option()
    show_progress: bool = option(True, "Show a progress bar while rolling out.", cli=False)

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        check_fields(self)  # each option's declared rule (options.py)
        if not self.checkpoints:
            raise UsageError("give at least one checkpoint")
        if not self.history:
            raise UsageError("--history needs at least one number of past steps, e.g. --history 1,2,4")
