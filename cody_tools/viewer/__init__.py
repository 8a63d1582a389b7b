"""Interactive 3-D latent-space browser in the web browser (viser is imported only when serving)."""

from .config import BrowseConfig
from .picking import pick_nearest_to_ray
from .projection import PROJECTIONS, project
from .serve import browse, check_port
from .state import CheckpointView, ViewerState, nearest_neighbours, neighbour_table, shared_counts

__all__ = ["BrowseConfig", "CheckpointView", "PROJECTIONS", "ViewerState", "browse", "check_port",
           "nearest_neighbours", "neighbour_table", "pick_nearest_to_ray", "project", "shared_counts"]
