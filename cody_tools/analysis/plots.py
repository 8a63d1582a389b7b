"""Pictures of latent maps: a grid of frame thumbnails and a coloured scatter plot."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from ..fileio import atomic_write_bytes


def grid_image(frames: np.ndarray, cells: np.ndarray, rows: int, cols: int, cell_px: int,
               background: int = 255) -> Image.Image:
    """Each frame (N, 3, H, W) uint8 as a ``cell_px`` thumbnail in its (row, col) cell.

    Row 0 is drawn at the bottom, so the picture has the scatter plot's orientation (y up).
    """
    canvas = np.full((rows * cell_px, cols * cell_px, 3), background, dtype=np.uint8)
    for frame, (r, c) in zip(frames, cells):
        thumb = Image.fromarray(np.ascontiguousarray(frame.transpose(1, 2, 0))).resize(
            (cell_px, cell_px), Image.Resampling.BILINEAR)
        top = (rows - 1 - int(r)) * cell_px
        canvas[top:top + cell_px, int(c) * cell_px:(int(c) + 1) * cell_px] = np.asarray(thumb)
    return Image.fromarray(canvas)


def save_png(image: Image.Image, path: Path) -> Path:
    """Write a PIL image as PNG, atomically."""
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return atomic_write_bytes(path, buf.getvalue())


def scatter_png(coords: np.ndarray, values: np.ndarray, label: str, title: str, path: Path,
                size_px: tuple[int, int] = (800, 700)) -> Path:
    """The 2-D map coloured by ``values`` with a colour bar, written as PNG."""
    fig = new_figure(size_px[0] / 100, size_px[1] / 100)
    ax = fig.add_subplot()
    sc = ax.scatter(coords[:, 0], coords[:, 1], c=values, s=10, cmap="viridis", linewidths=0)
    fig.colorbar(sc, ax=ax, label=label)
    ax.set_title(title)
    ax.set_xticks([])
    ax.set_yticks([])
    return save_figure(fig, path)


def new_figure(width_in: float, height_in: float, dpi: int = 100):
    """A matplotlib Figure on the Agg canvas (no pyplot, no global state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: Path) -> Path:
    """Write a Figure as PNG, atomically, without the version stamp (same input, same bytes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return atomic_write_bytes(path, buf.getvalue())


def mean_band(curves: list[dict[int, float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps common to every curve (step -> value), the mean, and the 95% t-interval half-width.

    The half-width is 0 for a single curve.
    """
    from scipy import stats

    steps = sorted(set.intersection(*[set(c) for c in curves]))
    values = np.array([[c[s] for s in steps] for c in curves], dtype=np.float64)
    mean = values.mean(axis=0)
    if len(curves) < 2:
        return np.array(steps), mean, np.zeros_like(mean)
    half = stats.t.ppf(0.975, len(curves) - 1) * values.std(axis=0, ddof=1) / np.sqrt(len(curves))
    return np.array(steps), mean, half
