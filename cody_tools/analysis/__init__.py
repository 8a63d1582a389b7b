"""Analysis of trained encoders: rollouts, grid snapping, t-SNE maps.

The names below are imported when first used (PEP 562): importing a light module of this
package (a command's options) imports neither torch nor scipy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

__all__ = ["Rollouts", "TsneConfig", "TsneResult", "collect", "grid_snap", "run_tsne"]

__getattr__, __dir__ = lazy_names(globals(), {
    "grid_snap": "grid", "Rollouts": "rollouts", "collect": "rollouts",
    "TsneConfig": "tsne_config", "TsneResult": "tsne", "run_tsne": "tsne"})

if TYPE_CHECKING:
    from .grid import grid_snap
    from .rollouts import Rollouts, collect
    from .tsne import TsneResult, run_tsne
    from .tsne_config import TsneConfig
