"""The options of ``bench.run_bench`` (and `cody bench`), torch-free so the command line reads
them without importing the networks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .config import ENCODER_UPDATES
from .device import resolve_device
from .errors import UsageError
from .method_table import METHODS, get_method
from .options import check_fields, option
from .tasks import get_task, task_names


@dataclass
class BenchConfig:
    """What ``run_bench`` measures (and the options of `cody bench`)."""

    task: str = option("cartpole-swingup", "Task whose action space and env are used.", choices=task_names)
    methods: list[str] = option(["cody", "curl", "pixel-sac", "rad"],
                                "Comma-separated methods; pixel-sac is always added for the ratios.",
                                comma_list=True, choices=lambda: METHODS)
    encoder_updates: list[str] = option(list(ENCODER_UPDATES), "Encoder updates to time for methods with an "
                                        "auxiliary loss (separate, joint); joint rows carry the suffix joint in brackets.",
                                        comma_list=True, choices=lambda: ENCODER_UPDATES)
    reference: bool = option(True, "Also time CoDy with the authors' pass structure (3 online fwd, 3 target "
                             "fwd, 2 bwd), for the x authors' passes column.")
    frozen: bool = option(True, "Also time the frozen-encoder transfer update on cached latents (no encoder pass).")
    batch: int = option(128, "Batch size of every update.", low=1, high=65_536)
    device: str = option("auto", "auto, cpu or cuda.", check=resolve_device)
    repeats: int = option(10, "Timed updates per method (after warm-up).", low=1, high=100_000)
    warmup: int = option(2, "Untimed updates per method first.", low=0, high=100_000)
    env_steps: int = option(50, "Timed environment steps.", low=1, high=1_000_000)
    amp: bool = option(False, "bfloat16 autocast.")
    compile: bool = option(False, "torch.compile the encoders (compiles first).")
    overrides: dict[str, Any] = option({}, "TrainConfig fields for every agent.", cli=False)

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        check_fields(self)  # each option's declared rule (options.py): batch, repeats, env_steps >= 1
        get_task(self.task)
        for m in self.methods:
            get_method(m)
        for u in self.encoder_updates:
            if u not in ENCODER_UPDATES:
                raise UsageError(f"unknown encoder update '{u}'; choose from: {', '.join(ENCODER_UPDATES)}")
