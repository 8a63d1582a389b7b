"""Building the browser's state: checkpoints checked, rollouts collected once, latents projected."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from ..analysis.rollouts import collect_shared, describe_policy, encode_rollouts, require_pixels
from ..encoders import EncoderSource, open_encoder
from ..errors import UsageError
from ..runs import encoder_file
from .config import BrowseConfig
from .projection import project
from .state import CheckpointView, ViewerState


def load_checkpoints(paths: list[str]) -> list[tuple[Path, EncoderSource]]:
    """Load every encoder; refuse state-sac checkpoints and checkpoints of different tasks or image sizes.

    Raises:
        CheckpointError: a file that is not a cody checkpoint.
        UsageError: state-sac, mixed tasks, or mixed image sizes.
    """
    loaded = []
    for p in paths:
        path = encoder_file(p)
        enc = open_encoder(path)
        require_pixels(enc, path)
        loaded.append((path, enc))
    tasks = {enc.task for _, enc in loaded}
    if len(tasks) > 1:
        listing = ", ".join(f"{path} ({enc.task})" for path, enc in loaded)
        raise UsageError(f"checkpoints must share one task to share observations, got: {listing}")
    # external encoders adapt to the frames; cody checkpoints need the size they were trained on
    sizes = {tuple(enc.spec.obs_shape[1:]) for _, enc in loaded if not enc.adapts}
    if len(sizes) > 1:
        raise UsageError(f"checkpoints must share one image size, got: {', '.join(sorted(map(str, sizes)))}")
    return loaded


def view_names(loaded: list[tuple[Path, EncoderSource]]) -> list[str]:
    """Unique dropdown labels: each source's title (run folder, method and training step)."""
    names: list[str] = []
    for _, enc in loaded:
        base = enc.title
        name, n = base, 2
        while name in names:
            name, n = f"{base} #{n}", n + 1
        names.append(name)
    return names


def build_state(cfg: BrowseConfig, loaded: list[tuple[Path, EncoderSource]] | None = None,
                warn: Callable[[str], None] | None = None) -> ViewerState:
    """Collect (or reuse cached) rollouts with the first checkpoint, encode them with the others, project.

    The rollouts' actions follow ``rollout_policy``: random when several checkpoints are
    compared and no ``--policy`` is given, else the chosen (or the lone checkpoint's own) policy.

    Args:
        cfg: the options (validated here).
        loaded: the result of ``load_checkpoints(cfg.checkpoints)`` when already at hand.
        warn: called with a one-line warning when a compared encoder's own policy drives the rollouts.
    """
    cfg.validate()
    loaded = loaded if loaded is not None else load_checkpoints(cfg.checkpoints)
    shared = collect_shared([path for path, _ in loaded], cfg.policy, episodes=cfg.episodes, seed=cfg.seed,
                            show_progress=cfg.show_progress, workers=cfg.workers, sources=[e for _, e in loaded])
    if shared.warning and warn is not None:
        warn(shared.warning)
    rollouts = shared.rollouts
    views: list[CheckpointView] = []
    reference = None
    for (path, enc), name in zip(loaded, view_names(loaded)):
        latents = rollouts.latents if path == shared.source else encode_rollouts(rollouts, enc)
        points = project(latents, cfg.projection, cfg.seed, reference)
        reference = points if reference is None else reference
        views.append(CheckpointView(name, latents, points))
    return ViewerState(rollouts, views, k=cfg.neighbours, coloring=cfg.coloring,
                       task=loaded[0][1].task, projection=cfg.projection,
                       compare=cfg.comparing, policy=describe_policy(shared.policy))
