"""cody_tools: train pixel-based RL agents with CoDy and analyse what their encoders learned."""

from .version import __version__
from .checkpoints import LoadedEncoder, LoadedPolicy, load_encoder
from .encoders import EncoderSource, load_policy, open_encoder
from .config import PRESETS, TrainConfig, make_config
from .errors import CheckpointError, NonFiniteLossError, UsageError
from .methods import METHODS
from .train import TrainResult, train

__all__ = [
    "CheckpointError", "EncoderSource", "LoadedEncoder", "LoadedPolicy", "METHODS", "NonFiniteLossError", "PRESETS",
    "TrainConfig", "TrainResult", "UsageError", "__version__", "load_encoder", "load_policy",
    "make_config", "open_encoder", "train",
]
