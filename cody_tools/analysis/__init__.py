"""Analysis of trained encoders: rollouts, grid snapping, t-SNE maps."""

from .grid import grid_snap
from .rollouts import Rollouts, collect
from .tsne import TsneConfig, TsneResult, run_tsne

__all__ = ["Rollouts", "TsneConfig", "TsneResult", "collect", "grid_snap", "run_tsne"]
