"""Options of ``browse`` (and `cody browse`), checked before any work starts."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..analysis.rollouts import POLICIES
from ..errors import UsageError
from ..analysis.coloring import COLORINGS
from .projection import PROJECTIONS


@dataclass
class BrowseConfig:
    """Options of the latent-space browser.

    Attributes:
        checkpoints: encoder.pt files or run folders, all of one task; rollouts use the first.
        host: address to bind (127.0.0.1: this machine only).
        port: TCP port of the web page (0: any free port).
        episodes: episodes to roll out (cached in the first run folder).
        policy: ``trained``, ``random`` or None (trained when the first run folder has policy.pt).
        projection: ``tsne`` or ``pca``.
        seed: seed of the rollouts and of t-SNE.
        neighbours: how many latent-space neighbours of a selected step to show.
        coloring: initial point colouring.
        show_progress: show a progress bar while rolling out.
    """

    checkpoints: list[str] = field(default_factory=list)
    host: str = "127.0.0.1"
    port: int = 8080
    episodes: int = 5
    policy: str | None = None
    projection: str = "tsne"
    seed: int = 0
    neighbours: int = 8
    coloring: str = "reward"
    show_progress: bool = True

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        if not self.checkpoints:
            raise UsageError("give at least one checkpoint (encoder.pt or its run folder)")
        if not 0 <= self.port <= 65535:
            raise UsageError(f"port must be in 0..65535, got {self.port}")
        if self.episodes < 1:
            raise UsageError(f"episodes must be at least 1, got {self.episodes}")
        if self.policy is not None and self.policy not in POLICIES:
            raise UsageError(f"unknown policy '{self.policy}'; choose trained or random")
        if self.projection not in PROJECTIONS:
            raise UsageError(f"unknown projection '{self.projection}'; choose one of: {', '.join(PROJECTIONS)}")
        if self.neighbours < 1:
            raise UsageError(f"neighbours must be at least 1, got {self.neighbours}")
        if self.coloring not in COLORINGS:
            raise UsageError(f"unknown colouring '{self.coloring}'; choose one of: {', '.join(COLORINGS)}")
