"""The browser's state as plain Python: data, colouring, checkpoint, selection and scrubbing,
and compare mode (two checkpoints side by side, their neighbour sets and how much they agree).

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
COMPARE_OFFSET = 1.25   # side by side, the clouds (each in [-1, 1]^3) sit at x = -1.25 and x = +1.25
CHUNK_VALUES = 1 << 22  # float64 values per block of pairwise differences in neighbour_table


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


def neighbour_table(latents: np.ndarray, k: int) -> np.ndarray:
    """Row i holds ``nearest_neighbours(latents, i, k)`` for every row at once.

    Returns:
        (T, min(k, T - 1)) int64 rows, nearest first, with the same distances and tie rule
        (ties by row index) as ``nearest_neighbours``.
    """
    lat = np.asarray(latents, dtype=np.float64)
    n = len(lat)
    width = max(0, min(k, n - 1))
    table = np.zeros((n, width), dtype=np.int64)
    if width == 0:
        return table
    chunk = max(1, CHUNK_VALUES // max(1, n * lat.shape[1]))
    for start in range(0, n, chunk):
        rows = np.arange(start, min(start + chunk, n))
        d = np.linalg.norm(lat[None, :, :] - lat[rows, None, :], axis=2)
        d[np.arange(len(rows)), rows] = -1.0          # itself first, then dropped
        table[rows] = np.argsort(d, axis=1, kind="stable")[:, 1:width + 1]
    return table


def shared_counts(table_a: np.ndarray, table_b: np.ndarray) -> np.ndarray:
    """(T,) number of row i's neighbours in ``table_a`` that are also among its neighbours in ``table_b``."""
    a, b = np.asarray(table_a), np.asarray(table_b)
    return (a[:, :, None] == b[:, None, :]).any(axis=2).sum(axis=1)


class ViewerState:
    """What the browser shows: the current checkpoint, colouring, selected step and its neighbours.

    Args:
        rollouts: the steps shared by every checkpoint (frames, rewards, episodes, ...).
        views: one ``CheckpointView`` per checkpoint, rows aligned with ``rollouts``.
        k: number of latent-space neighbours of a selected step.
        coloring: initial colouring, one of ``colorings_for(task)``.
        task: task name, for the title.
        projection: projection name, for the title.
        compare: compare mode: exactly two views, shown side by side at first; a selected step
            is selected in both, each with its own neighbours.
        policy: what made the rollouts (``rollouts.describe_policy``), for the title.

    Raises:
        UsageError: ``k`` below 1, or compare mode without exactly two views.
    """

    def __init__(self, rollouts: Rollouts, views: Sequence[CheckpointView], k: int = 8,
                 coloring: str = "reward", task: str = "", projection: str = "",
                 compare: bool = False, policy: str = "") -> None:
        if not views:
            raise ValueError("at least one checkpoint view is needed")
        for v in views:
            if len(v.latents) != len(rollouts) or len(v.points) != len(rollouts):
                raise ValueError(f"checkpoint view '{v.name}' does not have one row per rollout step")
        if len({v.name for v in views}) != len(views):
            raise ValueError("checkpoint view names must be unique")
        if k < 1:
            raise UsageError(f"neighbours must be at least 1, got {k}")
        if compare and len(views) != 2:
            raise UsageError(f"compare mode takes exactly two checkpoints, got {len(views)}")
        self.rollouts = rollouts
        self.views = list(views)
        self.k = k
        self.task = task
        self.projection = projection
        self.policy = policy
        self.compare = compare
        self.side_by_side = compare    # compare mode may also show one checkpoint at a time
        self.checkpoint = 0
        self.coloring = ""
        self.set_coloring(coloring)
        self.initial_coloring = self.coloring
        self.selected: int | None = None
        self.neighbours = np.zeros(0, dtype=np.int64)
        self.neighbour_sets: dict[int, np.ndarray] = {}
        self.episode = int(rollouts.episodes[0]) if len(rollouts) else 0
        self.playing = False
        self._agreement: float | None = None

    def fork(self) -> "ViewerState":
        """A new state over the same data, as a newly opened page first sees it.

        The rollouts and views are shared (not copied), and so is compare mode's agreement once
        computed; the fork has its own colouring (the initial one), checkpoint and selection.
        """
        other = ViewerState(self.rollouts, self.views, k=self.k, coloring=self.initial_coloring,
                            task=self.task, projection=self.projection, compare=self.compare,
                            policy=self.policy)
        other._agreement = self._agreement
        return other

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
        """Largest side of a shown cloud's bounding box (1 for a degenerate cloud)."""
        sides = [float((p.max(axis=0) - p.min(axis=0)).max()) if len(p) else 0.0
                 for p in (self.views[i].points for i in self.shown)]
        side = max(sides)
        return side if side > 0 else 1.0

    # which clouds are drawn, and where
    @property
    def shown(self) -> list[int]:
        """Indices of the views drawn: both side by side in compare mode, else the current one."""
        return [0, 1] if self.side_by_side else [self.checkpoint]

    def offset(self, view: int) -> np.ndarray:
        """(3,) world position of a view's cloud: along x side by side, else the origin."""
        out = np.zeros(3, dtype=np.float32)
        if self.side_by_side:
            out[0] = COMPARE_OFFSET if view == 1 else -COMPARE_OFFSET
        return out

    def world_points(self, view: int) -> np.ndarray:
        """(T, 3) positions of a view's points in the scene (its projection plus its offset)."""
        return self.views[view].points + self.offset(view)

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
    @property
    def side_by_side_label(self) -> str:
        """The checkpoint menu's entry of compare mode ('' without compare mode)."""
        return f"{self.views[0].name} and {self.views[1].name} side by side" if self.compare else ""

    @property
    def choices(self) -> list[str]:
        """Entries of the checkpoint menu: side by side first in compare mode, then each checkpoint."""
        names = [v.name for v in self.views]
        return [self.side_by_side_label, *names] if self.compare else names

    @property
    def choice(self) -> str:
        """The checkpoint menu's current entry."""
        return self.side_by_side_label if self.side_by_side else self.view.name

    def set_checkpoint(self, checkpoint: int | str) -> None:
        """Show one checkpoint alone (index or name), or both (``side_by_side_label``, compare mode).

        The selected step stays selected; its neighbours are found in each shown latent space.
        """
        if isinstance(checkpoint, str) and self.compare and checkpoint == self.side_by_side_label:
            self.show_side_by_side()
            return
        if isinstance(checkpoint, str):
            if checkpoint not in self.choices:
                raise UsageError(f"unknown checkpoint '{checkpoint}'; choose one of: {', '.join(self.choices)}")
            checkpoint = [v.name for v in self.views].index(checkpoint)
        if not 0 <= checkpoint < len(self.views):
            raise UsageError(f"checkpoint index {checkpoint} out of range 0..{len(self.views) - 1}")
        self.checkpoint = int(checkpoint)
        self.side_by_side = False
        if self.selected is not None:
            self.select(self.selected)

    def show_side_by_side(self) -> None:
        """Back to compare mode's two clouds side by side (the first checkpoint is the current one)."""
        if not self.compare:
            raise UsageError(f"side by side needs compare mode with exactly two checkpoints, "
                             f"got {len(self.views)} without it")
        self.checkpoint = 0
        self.side_by_side = True
        if self.selected is not None:
            self.select(self.selected)

    # selection
    def select(self, index: int) -> None:
        """Select a step (row): its episode becomes the scrubbed one, its neighbours are found."""
        if not 0 <= index < len(self.rollouts):
            raise IndexError(f"step row {index} out of range 0..{len(self.rollouts) - 1}")
        views = sorted({self.checkpoint, *([0, 1] if self.compare else [])})
        sets = {v: nearest_neighbours(self.views[v].latents, int(index), self.k) for v in views}
        self.neighbour_sets, self.neighbours = sets, sets[self.checkpoint]
        self.episode = int(self.rollouts.episodes[index])
        self.selected = int(index)   # last: a reader that sees it sees its neighbours too

    def clear(self) -> None:
        """Select nothing (and stop playing)."""
        self.selected = None
        self.neighbours = np.zeros(0, dtype=np.int64)
        self.neighbour_sets = {}
        self.playing = False

    def pick(self, origin: Sequence[float], direction: Sequence[float]) -> int | None:
        """Select the point nearest to a click ray over every shown cloud (at its world position);
        a click on empty space changes nothing. Side by side, the step is selected in both clouds.

        Returns:
            The selected row, or None when no point is within ``pick_radius`` of the ray.
        """
        points = np.concatenate([self.world_points(v) for v in self.shown])
        index = pick_nearest_to_ray(points, origin, direction, self.pick_radius)
        if index is None:
            return None
        row = index % len(self.rollouts)
        self.select(row)
        return row

    # compare mode: how far the two latent spaces agree on neighbours
    @property
    def neighbour_count(self) -> int:
        """How many neighbours a step has (``k``, or every other step when there are fewer)."""
        return max(0, min(self.k, len(self.rollouts) - 1))

    def shared_count(self) -> int | None:
        """In compare mode, how many of the selected step's neighbours in the first checkpoint
        are also among its neighbours in the second (None: not compare mode, or nothing selected)."""
        if not self.compare or self.selected is None:
            return None
        return int(np.intersect1d(self.neighbour_sets[0], self.neighbour_sets[1]).size)

    def agreement(self) -> float | None:
        """Compare mode's agreement score: the mean of ``shared_count`` over every step (0 to
        ``neighbour_count``); None without compare mode. Computed once."""
        if not self.compare:
            return None
        if self._agreement is None:
            a, b = (neighbour_table(v.latents, self.k) for v in self.views)
            counts = shared_counts(a, b)
            self._agreement = float(counts.mean()) if len(counts) else 0.0
        return self._agreement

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

    def trajectory(self, view: int | None = None) -> np.ndarray:
        """(L, 3) projected points of the current episode in step order, in a view's own
        coordinates (default: the current view; add ``offset(view)`` for world positions)."""
        points = self.points if view is None else self.views[view].points
        return points[self.episode_rows()]

    def info(self) -> dict[str, object]:
        """What the panel shows about the selected step (empty when nothing is selected)."""
        if self.selected is None:
            return {}
        i = self.selected
        return {"row": i, "episode": int(self.rollouts.episodes[i]), "step": int(self.rollouts.steps[i]),
                "reward": float(self.rollouts.rewards[i]),
                "action": [float(a) for a in self.rollouts.actions[i]],
                "checkpoint": self.choice, "shared": self.shared_count()}
