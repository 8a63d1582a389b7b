"""Frames as GUI pictures: one frame enlarged, and a strip of neighbour thumbnails."""

from __future__ import annotations

import numpy as np


def frame_image(frame: np.ndarray, scale: int = 3) -> np.ndarray:
    """(3, H, W) uint8 frame -> (H*scale, W*scale, 3), enlarged without blurring."""
    hwc = np.ascontiguousarray(np.asarray(frame, dtype=np.uint8).transpose(1, 2, 0))
    return hwc.repeat(scale, axis=0).repeat(scale, axis=1)


def thumbnail_grid(frames: np.ndarray, cols: int = 4, pad: int = 2, background: int = 255) -> np.ndarray:
    """(N, 3, H, W) frames -> one (rows*(H+pad)+pad, cols*(W+pad)+pad, 3) image, row-major."""
    frames = np.asarray(frames, dtype=np.uint8)
    n, _, h, w = frames.shape if frames.ndim == 4 else (0, 3, 1, 1)
    cols = max(1, min(cols, n))
    rows = max(1, -(-n // cols))
    out = np.full((rows * (h + pad) + pad, cols * (w + pad) + pad, 3), background, dtype=np.uint8)
    for i in range(n):
        r, c = divmod(i, cols)
        top, left = pad + r * (h + pad), pad + c * (w + pad)
        out[top:top + h, left:left + w] = frames[i].transpose(1, 2, 0)
    return out
