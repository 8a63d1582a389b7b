"""cody_tools: train pixel-based RL agents with CoDy and analyse what their encoders learned.

The public names below are imported when first used (PEP 562), so ``import cody_tools`` and the
``cody`` command line start without torch; ``from cody_tools import train`` imports what it needs.
"""

from __future__ import annotations

import sys
import types
from typing import TYPE_CHECKING, Any

from .lazy import lazy_names
from .version import __version__

__all__ = [
    "CheckpointError", "EncoderSource", "LoadedEncoder", "LoadedPolicy", "METHODS", "NonFiniteLossError", "PRESETS",
    "TrainConfig", "TrainResult", "UsageError", "__version__", "load_encoder", "load_policy",
    "make_config", "open_encoder", "train",
]

# public name -> the module that defines it
_HOMES = {
    "CheckpointError": "errors", "NonFiniteLossError": "errors", "UsageError": "errors",
    "LoadedEncoder": "checkpoints", "LoadedPolicy": "checkpoints", "load_encoder": "checkpoints",
    "EncoderSource": "encoders", "load_policy": "encoders", "open_encoder": "encoders",
    "PRESETS": "config", "TrainConfig": "config", "make_config": "config",
    "METHODS": "method_table", "TrainResult": "train", "train": "train",
}
__getattr__, __dir__ = lazy_names(globals(), _HOMES)

if TYPE_CHECKING:
    from .checkpoints import LoadedEncoder, LoadedPolicy, load_encoder
    from .config import PRESETS, TrainConfig, make_config
    from .encoders import EncoderSource, load_policy, open_encoder
    from .errors import CheckpointError, NonFiniteLossError, UsageError
    from .method_table import METHODS
    from .train import TrainResult, train


class _Package(types.ModuleType):
    """This package, keeping a public name over its submodule of the same name: importing
    ``cody_tools.train`` would bind the module here, but ``cody_tools.train`` is the function."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _HOMES and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
