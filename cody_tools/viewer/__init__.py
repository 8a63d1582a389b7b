"""Interactive 3-D latent-space browser in the web browser (viser is imported only when serving).

The names below are imported when first used (PEP 562): ``viewer.config`` (the options of
`cody browse`) imports neither torch nor the browser.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

__all__ = ["BrowseConfig", "CheckpointView", "PROJECTIONS", "ViewerState", "browse", "check_port",
           "nearest_neighbours", "neighbour_table", "pick_nearest_to_ray", "project", "shared_counts"]

__getattr__, __dir__ = lazy_names(globals(), {
    "BrowseConfig": "config", "pick_nearest_to_ray": "picking", "PROJECTIONS": "config",
    "project": "projection", "browse": "serve", "check_port": "serve", "CheckpointView": "state",
    "ViewerState": "state", "nearest_neighbours": "state", "neighbour_table": "state",
    "shared_counts": "state"})

if TYPE_CHECKING:
    from .config import PROJECTIONS, BrowseConfig
    from .picking import pick_nearest_to_ray
    from .projection import project
    from .serve import browse, check_port
    from .state import CheckpointView, ViewerState, nearest_neighbours, neighbour_table, shared_counts
