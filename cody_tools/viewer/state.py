"""The browser's state as plain Python: data, colouring, checkpoint, selection and scrubbing.

Nothing here knows about viser; ``app.py`` draws whatever this state holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..analysis.rollouts import Rollouts
from ..errors import UsageError
from ..analysis.coloring import canonical_coloring, check_coloring, color_label, color_values, colorings_for
from .colors import CATEGORICAL, to_rgb
from .picking import pick_nearest_to_ray

PICK_FRACTION = 0.025   # click tolerance, as a fraction of the cloud's extent
POINT_FRACTION = 0.015  # drawn point size, likewise (smaller than the tolerance)


@dataclass
class CheckpointView:
    """One checkpoint's view of the shared rollouts.

    Attributes:
        name: label shown in the checkpoint dropdown (unique).
        latents: (T, d) latents of every rollout step under this checkpoint's encoder.
        points: (T, 3) their 3-D projection.
    """

    name: str
    latents: np.ndarray
    points: np.ndarray


def nearest_neighbours(latents: np.ndarray, index: int, k: int) -> np.ndarray:
    """Rows of the ``k`` latents closest (Euclidean) to row ``index``, itself excluded.

    Ties are broken by row index; fewer than k rows come back when there are fewer others.
    """
    d = np.linalg.norm(latents.astype(np.float64) - latents[index].astype(np.float64), axis=1)
    order = np.lexsort((np.arange(len(d)), d))
    return order[order != index][:k]


class ViewerState:
    """What the browser shows: the current checkpoint, colouring, selected step and its neighbours.

    Args:
        rollouts: the steps shared by every checkpoint (frames, rewards, episodes, ...).
        views: one ``CheckpointView`` per checkpoint, rows aligned with ``rollouts``.
        k: number of latent-space neighbours of a selected step.
        coloring: initial colouring, one of ``colorings_for(task)``.
        task: task name, for the title.
        projection: projection name, for the title.
    """

    def __init__(self, rollouts: Rollouts, views: Sequence[CheckpointView], k: int = 8,
                 coloring: str = "reward", task: str = "", projection: str = "") -> None:
        if not views:
            raise ValueError("at least one checkpoint view is needed")
        for v in views:
            if len(v.latents) != len(rollouts) or len(v.points) != len(rollouts):
                raise ValueError(f"checkpoint view '{v.name}' does not have one row per rollout step")
        if len({v.name for v in views}) != len(views):
            raise ValueError("checkpoint view names must be unique")
        if k < 1:
            raise UsageError(f"neighbours must be at least 1, got {k}")
        self.rollouts = rollouts
        self.views = list(views)
        self.k = k
        self.task = task
        self.projection = projection
        self.checkpoint = 0
        self.coloring = ""
        self.set_coloring(coloring)
        self.selected: int | None = None
        self.neighbours = np.zeros(0, dtype=np.int64)
        self.episode = int(rollouts.episodes[0]) if len(rollouts) else 0
        self.playing = False

    # data of the current checkpoint
    @property
    def view(self) -> CheckpointView:
        """The current checkpoint's view."""
        return self.views[self.checkpoint]

    @property
    def points(self) -> np.ndarray:
        """(T, 3) projected points of the current checkpoint."""
        return self.view.points

    @property
    def extent(self) -> float:
        """Largest side of the cloud's bounding box (1 for a degenerate cloud)."""
        pts = self.points
        side = float((pts.max(axis=0) - pts.min(axis=0)).max()) if len(pts) else 0.0
        return side if side > 0 else 1.0

    @property
    def pick_radius(self) -> float:
        """Largest distance of a click ray from a point that still picks it."""
        return PICK_FRACTION * self.extent

    @property
    def point_size(self) -> float:
        """Drawn size of a point in scene units."""
        return POINT_FRACTION * self.extent

    # colouring
    @property
    def colorings(self) -> list[str]:
        """The colourings of the task (the general ones, then its state variables by name)."""
        return colorings_for(self.task)

    def set_coloring(self, coloring: str) -> None:
        """Colour points by ``reward``, ``step``, ``episode``, ``action``, ``qvel`` or a state
        variable of the task (``pole angle``, ``qpos[1]``, ...)."""
        check_coloring(coloring, self.task or None)
        self.coloring = canonical_coloring(coloring, self.task) if self.task else coloring

    @property
    def coloring_label(self) -> str:
        """What the current colouring shows, for the legend."""
        return color_label(self.coloring, self.task or None)

    def point_values(self) -> np.ndarray:
        """One value per step for the current colouring."""
        return color_values(self.rollouts, self.coloring, self.task or None)

    def colors(self) -> np.ndarray:
        """(T, 3) uint8 point colours for the current colouring."""
        return to_rgb(self.point_values(), self.coloring in CATEGORICAL)

    # checkpoints
    def set_checkpoint(self, checkpoint: int | str) -> None:
        """Switch to another checkpoint (index or name); the selected step stays selected."""
        if isinstance(checkpoint, str):
            names = [v.name for v in self.views]
            if checkpoint not in names:
                raise UsageError(f"unknown checkpoint '{checkpoint}'; choose one of: {', '.join(names)}")
            checkpoint = names.index(checkpoint)
        if not 0 <= checkpoint < len(self.views):
            raise UsageError(f"checkpoint index {checkpoint} out of range 0..{len(self.views) - 1}")
        self.checkpoint = int(checkpoint)
        if self.selected is not None:
            self.select(self.selected)

    # selection
    def select(self, index: int) -> None:
        """Select a step (row): its episode becomes the scrubbed one, its neighbours are found."""
        if not 0 <= index < len(self.rollouts):
            raise IndexError(f"step row {index} out of range 0..{len(self.rollouts) - 1}")
        self.selected = int(index)
        self.episode = int(self.rollouts.episodes[index])
        self.neighbours = nearest_neighbours(self.view.latents, self.selected, self.k)

    def clear(self) -> None:
        """Select nothing (and stop playing)."""
        self.selected = None
        self.neighbours = np.zeros(0, dtype=np.int64)
        self.playing = False

    def pick(self, origin: Sequence[float], direction: Sequence[float]) -> int | None:
        """Select the point nearest to a click ray; a click on empty space changes nothing.

        Returns:
            The selected row, or None when no point is within ``pick_radius`` of the ray.
        """
        index = pick_nearest_to_ray(self.points, origin, direction, self.pick_radius)
        if index is not None:
            self.select(index)
        return index

    @property
    def panel_visible(self) -> bool:
        """Whether the frame panel has a step to show."""
        return self.selected is not None

    # episode scrubbing
    def episode_rows(self, episode: int | None = None) -> np.ndarray:
        """Rows of an episode (default: the current one) in step order."""
        ep = self.episode if episode is None else episode
        rows = np.flatnonzero(self.rollouts.episodes == ep)
        return rows[np.argsort(self.rollouts.steps[rows], kind="stable")]

    @property
    def position(self) -> int:
        """Position of the selected step within its episode (0 when nothing is selected)."""
        if self.selected is None:
            return 0
        return int(np.flatnonzero(self.episode_rows() == self.selected)[0])

    def scrub(self, position: int) -> int:
        """Select the step at ``position`` of the current episode, clamped to its ends.

        Returns:
            The selected row.
        """
        rows = self.episode_rows()
        row = int(rows[int(np.clip(position, 0, len(rows) - 1))])
        self.select(row)
        return row

    def advance(self, delta: int = 1) -> bool:
        """Move the selection ``delta`` steps through its episode; False when it cannot move."""
        before = self.selected
        self.scrub(self.position + delta if before is not None else 0)
        return self.selected != before

    def toggle_play(self) -> bool:
        """Start or stop playing the episode; starting at its last step restarts it.

        Returns:
            Whether it is now playing.
        """
        if self.playing:
            self.playing = False
            return False
        rows = self.episode_rows()
        if self.selected is None or self.selected == rows[-1]:
            self.scrub(0)
        self.playing = True
        return True

    def trajectory(self) -> np.ndarray:
        """(L, 3) projected points of the current episode in step order."""
        return self.points[self.episode_rows()]

    def info(self) -> dict[str, object]:
        """What the panel shows about the selected step (empty when nothing is selected)."""
        if self.selected is None:
            return {}
        i = self.selected
        return {"row": i, "episode": int(self.rollouts.episodes[i]), "step": int(self.rollouts.steps[i]),
                "reward": float(self.rollouts.rewards[i]),
                "action": [float(a) for a in self.rollouts.actions[i]],
                "checkpoint": self.view.name}
