"""The scene nodes of one drawn cloud: points, selection marker, neighbours, trajectory and name."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .state import ViewerState

if TYPE_CHECKING:
    from viser import SceneApi

SELECTION_RGB = (230, 30, 30)
NEIGHBOUR_RGB = (255, 60, 200)
LABEL_HEIGHT = 1.15                  # a cloud's name, above its cube [-1, 1]^3


class CloudSlot:
    """The scene nodes of one drawn cloud, under a frame node that places it in the world.

    The frame holds the points, the selection marker, the neighbours, the selected episode's
    trajectory and the checkpoint's name, all in the cloud's own coordinates.

    Args:
        scene: where to draw: one client's ``client.scene`` (or the server's, seen by all).
        root: the frame's scene name (e.g. ``/cloud0``).
        state: the state, for sizes and the first colours.
    """

    def __init__(self, scene: "SceneApi", root: str, state: ViewerState) -> None:
        size = state.point_size
        self.scene = scene
        self.root = root
        self.view: int | None = None
        self.frame = scene.add_frame(root, show_axes=False)
        self.cloud = scene.add_point_cloud(f"{root}/latents", state.points, state.colors(), point_size=size,
                                           point_shape="circle")
        # the marker is a point cloud of one point (moved by its node's position), not a sphere mesh:
        # a lit mesh makes each page build its lighting shaders on the first click, about 8 s
        # with software WebGL (a headless or remote browser) before the page shows the selection
        self.marker = scene.add_point_cloud(f"{root}/selection", np.zeros((1, 3), np.float32), SELECTION_RGB,
                                            point_size=3.0 * size, point_shape="circle", visible=False)
        self.near = scene.add_point_cloud(f"{root}/neighbours", np.zeros((1, 3), np.float32), NEIGHBOUR_RGB,
                                          point_size=1.6 * size, point_shape="circle", visible=False)
        self.label = scene.add_label(f"{root}/name", " ", position=(0.0, 0.0, LABEL_HEIGHT),
                                     anchor="bottom-center", visible=False)
        self.path: Any = None
        self._drawn: tuple[int, int] | None = None

    def show_view(self, state: ViewerState, view: int | None, colors: np.ndarray) -> None:
        """Draw view ``view`` of the state at its offset (None: hide this slot)."""
        self.view = view
        self.frame.visible = view is not None
        if view is None:
            return
        self.frame.position = tuple(float(x) for x in state.offset(view))
        self.cloud.points = state.views[view].points
        self.cloud.colors = colors
        self.label.text = state.views[view].name
        self.label.visible = state.side_by_side

    def show_selection(self, state: ViewerState) -> None:
        """Draw the selected step, its neighbours in this view's latent space, and its episode."""
        selected = self.view is not None and state.selected is not None
        neighbours = state.neighbour_sets.get(self.view, np.zeros(0, np.int64)) if selected else []
        self.marker.visible = selected
        self.near.visible = selected and len(neighbours) > 0
        self._draw_trajectory(state if selected else None)
        if not selected:
            return
        points = state.views[self.view].points
        self.marker.position = tuple(float(x) for x in points[state.selected])
        if len(neighbours):
            self.near.points = points[neighbours]
            self.near.colors = np.tile(np.array(NEIGHBOUR_RGB, np.uint8), (len(neighbours), 1))

    def _draw_trajectory(self, state: ViewerState | None) -> None:
        key = (self.view, state.episode) if state is not None else None
        if key == self._drawn:
            return
        if self.path is not None:
            self.path.remove()
            self.path = None
        traj = state.trajectory(self.view) if state is not None else np.zeros((0, 3))
        if len(traj) >= 2:
            # segments from light (episode start) to dark (its end) show the direction of time
            shade = np.linspace(200, 20, len(traj) - 1).round().astype(np.uint8)
            colors = np.repeat(np.stack([shade] * 3, axis=1)[:, None, :], 2, axis=1)
            self.path = self.scene.add_line_segments(
                f"{self.root}/trajectory", np.stack([traj[:-1], traj[1:]], axis=1), colors, thickness=2.0,
                thickness_units="screen")
        self._drawn = key
