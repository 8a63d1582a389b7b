"""t-SNE maps of rollout latents, snapped onto an image grid by an optimal assignment."""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..encoders import open_encoder
from ..errors import UsageError
from ..fileio import atomic_write_bytes
from ..runs import analysis_dir, encoder_file
from .coloring import COLORINGS, check_coloring, color_label, color_values, state_help
from .grid import grid_snap
from .plots import grid_image, save_png, scatter_png
from ..options import SEED, check_fields, option
from .rollouts import check_policy, collect



@dataclass
class TsneConfig:
    """Options of ``run_tsne`` (and `cody tsne`)."""

    checkpoint: str = option(..., "encoder.pt, or the run folder holding it.", argument=True, path="in")
    episodes: int = option(5, "Episodes to roll out (cached in the run folder).", low=1, high=10_000)
    points: int = option(600, "Steps sampled evenly from the rollouts.", low=2, high=100_000)
    grid: str = option("30x20", "Grid as ROWSxCOLS; needs at least --points cells.", check=lambda t: parse_grid(t))
    perplexity: float = option(30.0, "t-SNE perplexity.", above=0, high=10_000)
    seed: int = option(0, "Seed of rollouts and t-SNE.", **SEED)
    color: str = option("reward", f"Scatter colouring: {', '.join(COLORINGS)}, or {state_help()}.",
                        flag="color-by|color", check=check_coloring)
    out: str | None = option(None, "Output folder (default: <run folder>/analysis).", path="out")
    policy: str | None = option(None, "trained, random, or a policy.pt / run folder (default: trained when policy.pt exists).",
                                check=check_policy)
    cell_px: int = option(48, "Thumbnail size of each grid cell in pixels.", low=4, high=512)
    show_progress: bool = option(True, "Show a progress bar while rolling out.", cli=False)

    def validate(self) -> tuple[int, int]:
        """Raise UsageError on the first bad option; return the grid's (rows, cols)."""
        check_fields(self)  # each option's declared rule (options.py)
        rows, cols = parse_grid(self.grid)
        check_coloring(self.color)
        for name, low in (("episodes", 1), ("points", 2), ("cell_px", 4)):
            if getattr(self, name) < low:
                raise UsageError(f"{name} must be at least {low}, got {getattr(self, name)}")
        if self.points > rows * cols:
            raise UsageError(f"{self.points} points do not fit a {rows}x{cols} grid ({rows * cols} cells); "
                             "use a larger --grid or fewer --points")
        check_policy(self.policy)
        return rows, cols


@dataclass
class TsneResult:
    """Paths of what ``run_tsne`` wrote, and how many points it placed."""

    grid_png: Path
    scatter_png: Path
    npz: Path
    points: int
    rows: int
    cols: int


def parse_grid(text: str) -> tuple[int, int]:
    """'30x20' -> (30, 20) rows and columns."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match or int(match[1]) < 1 or int(match[2]) < 1:
        raise UsageError(f"grid '{text}' is not RxC with positive integers (e.g. 30x20)")
    return int(match[1]), int(match[2])


def sample_evenly(total: int, n: int) -> np.ndarray:
    """``n`` indices spread evenly over ``range(total)`` (all of them when n >= total)."""
    if n >= total:
        return np.arange(total)
    return np.unique(np.linspace(0, total - 1, n).round().astype(np.int64))


def embed(latents: np.ndarray, perplexity: float, seed: int) -> np.ndarray:
    """2-D t-SNE (scikit-learn, PCA initialisation) of (N, d) latents."""
    from sklearn.manifold import TSNE

    return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed,
                learning_rate="auto").fit_transform(latents.astype(np.float64)).astype(np.float32)


def run_tsne(cfg: TsneConfig) -> TsneResult:
    """Collect (or reuse) rollouts, embed their latents with t-SNE, snap to the grid, write files.

    Writes ``tsne_grid.png``, ``tsne_scatter.png`` and ``tsne.npz`` into ``cfg.out``
    (default ``<run folder>/analysis/``).

    Raises:
        UsageError: bad options, a state-sac checkpoint. CheckpointError: not a checkpoint.
    """
    rows, cols = cfg.validate()
    path = encoder_file(cfg.checkpoint)
    source = open_encoder(path)
    task = source.task
    check_coloring(cfg.color, task)
    rollouts = collect(path, episodes=cfg.episodes, policy=cfg.policy, seed=cfg.seed,
                       show_progress=cfg.show_progress, source=source)
    idx = sample_evenly(len(rollouts), cfg.points)
    if cfg.perplexity <= 0 or cfg.perplexity >= len(idx):
        raise UsageError(f"perplexity must be in (0, {len(idx)}) for {len(idx)} points, got {cfg.perplexity}")
    latents = rollouts.latents[idx]
    coords = embed(latents, cfg.perplexity, cfg.seed)
    cells = grid_snap(coords, rows, cols)
    out = Path(cfg.out) if cfg.out else analysis_dir(path)
    values, label = color_values(rollouts, cfg.color, task)[idx], color_label(cfg.color, task)
    grid_png = save_png(grid_image(rollouts.frames[idx], cells, rows, cols, cfg.cell_px), out / "tsne_grid.png")
    title = f"t-SNE of {len(idx)} latents ({source.name}), colour: {label}"
    scatter = scatter_png(coords, values, label, title, out / "tsne_scatter.png")
    buf = io.BytesIO()
    np.savez(buf, latents=latents, coords=coords, cells=cells, rewards=rollouts.rewards[idx],
             steps=rollouts.steps[idx], episodes=rollouts.episodes[idx], frame_index=idx,
             grid=np.array([rows, cols]), perplexity=np.float64(cfg.perplexity), seed=np.int64(cfg.seed))
    npz = atomic_write_bytes(out / "tsne.npz", buf.getvalue())
    return TsneResult(grid_png, scatter, npz, len(idx), rows, cols)
