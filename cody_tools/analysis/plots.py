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
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    sc = ax.scatter(coords[:, 0], coords[:, 1], c=values, s=10, cmap="viridis", linewidths=0)
    fig.colorbar(sc, ax=ax, label=label)
    ax.set_title(title)
    ax.set_xticks([])
    ax.set_yticks([])
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return atomic_write_bytes(path, buf.getvalue())
