"""3-D projections of latents (PCA or t-SNE), scaled into the cube [-1, 1]^3."""

from __future__ import annotations

import numpy as np

from ..errors import UsageError
from .config import PROJECTIONS
EXACT_TSNE_MAX = 300


def pca_3d(latents: np.ndarray) -> np.ndarray:
    """The first three principal components of (N, d) latents (zero columns when d or N < 3).

    Signs are fixed (each axis' largest coordinate is positive), so the result is deterministic.
    """
    x = np.asarray(latents, dtype=np.float64)
    x = x - x.mean(axis=0, keepdims=True)
    out = np.zeros((x.shape[0], 3))
    if x.shape[0] == 0:
        return out
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    coords = x @ vt[:3].T
    for j in range(coords.shape[1]):
        if coords[np.argmax(np.abs(coords[:, j])), j] < 0:
            coords[:, j] *= -1
    out[:, :coords.shape[1]] = coords
    return out


def tsne_3d(latents: np.ndarray, seed: int = 0, perplexity: float = 30.0) -> np.ndarray:
    """3-D t-SNE (scikit-learn, PCA initialisation, fixed seed) of (N, d) latents.

    The perplexity is lowered for small N so that it stays below N / 3. Up to ``EXACT_TSNE_MAX``
    points the exact gradient is used: there it is faster than Barnes-Hut's threads.
    """
    from sklearn.manifold import TSNE

    n = len(latents)
    if n < 5:
        raise UsageError(f"t-SNE needs at least 5 steps, got {n}; use --projection pca or more --episodes")
    perplexity = min(perplexity, (n - 1) / 3)
    method = "exact" if n <= EXACT_TSNE_MAX else "barnes_hut"
    return TSNE(n_components=3, perplexity=perplexity, init="pca", random_state=seed,
                learning_rate="auto", method=method).fit_transform(np.asarray(latents, dtype=np.float64))


def normalise(points: np.ndarray) -> np.ndarray:
    """Centre points on their mean and scale uniformly so the largest |coordinate| is 1."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return p.astype(np.float32)
    p = p - p.mean(axis=0, keepdims=True)
    scale = np.abs(p).max()
    return (p / scale if scale > 0 else p).astype(np.float32)


def align(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Rotate (or reflect) centred points to best match a reference of the same rows.

    Orthogonal Procrustes: switching checkpoints keeps the cloud's orientation where it can.
    """
    a = points - points.mean(axis=0)
    b = reference - reference.mean(axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    return a @ (u @ vt)


def project(latents: np.ndarray, method: str, seed: int = 0,
            reference: np.ndarray | None = None) -> np.ndarray:
    """(N, d) latents -> (N, 3) float32 points in [-1, 1]^3.

    Args:
        latents: the latents, one row per step.
        method: ``pca`` or ``tsne``.
        seed: seed of t-SNE.
        reference: an earlier projection of the same steps to align to (another checkpoint).
    """
    if method == "pca":
        pts = pca_3d(latents)
    elif method == "tsne":
        pts = tsne_3d(latents, seed)
    else:
        raise UsageError(f"unknown projection '{method}'; choose one of: {', '.join(PROJECTIONS)}")
    pts = normalise(pts).astype(np.float64)
    if reference is not None and len(pts):
        pts = normalise(align(pts, np.asarray(reference, dtype=np.float64)))
    return pts.astype(np.float32)
