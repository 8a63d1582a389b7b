"""Picking a point of a cloud with a click ray: the point nearest to the ray, in front of it."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def pick_nearest_to_ray(points: np.ndarray, origin: Sequence[float] | np.ndarray,
                        direction: Sequence[float] | np.ndarray, max_dist: float) -> int | None:
    """Index of the point closest (perpendicular distance) to a ray, or None.

    Only points in front of the origin count (positive distance along the ray). Among points
    equally close to the ray, the one nearer the origin wins.

    Args:
        points: (N, 3) point positions.
        origin: ray origin, e.g. the camera position of a click.
        direction: ray direction; it need not be of unit length.
        max_dist: points farther than this from the ray are never picked.

    Returns:
        The index of the picked point, or None when no point lies within ``max_dist``.

    Raises:
        ValueError: a zero direction or points not of shape (N, 3).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(d)
    if not np.isfinite(norm) or norm == 0:
        raise ValueError("ray direction must be a non-zero vector")
    d = d / norm
    rel = pts - o
    along = rel @ d                                   # distance along the ray
    perp = np.linalg.norm(rel - along[:, None] * d, axis=1)
    ok = (along > 0) & (perp <= max_dist)
    if not ok.any():
        return None
    candidates = np.flatnonzero(ok)
    best = np.lexsort((along[candidates], perp[candidates]))[0]
    return int(candidates[best])
