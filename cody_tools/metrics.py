"""Accumulates per-update metrics on the device and checks them for non-finite values."""

from __future__ import annotations

import torch

from .errors import NonFiniteLossError


class MetricAccumulator:
    """Sums metric tensors without host synchronisation; ``summary`` reads them once.

    It also remembers, per metric, the first environment step at which the value was
    not finite, so a NaN is reported with its exact step.
    """

    def __init__(self) -> None:
        self._sums: dict[str, torch.Tensor] = {}
        self._counts: dict[str, int] = {}
        self._first_bad: dict[str, torch.Tensor] = {}

    def add(self, metrics: dict[str, torch.Tensor], step: int) -> None:
        for name, value in metrics.items():
            value = value.detach().float()
            if name not in self._sums:
                self._sums[name] = torch.zeros((), device=value.device)
                self._counts[name] = 0
                self._first_bad[name] = torch.full((), -1, dtype=torch.long, device=value.device)
            self._sums[name] += value
            self._counts[name] += 1
            bad = ~torch.isfinite(value) & (self._first_bad[name] < 0)
            self._first_bad[name] = torch.where(bad, torch.full_like(self._first_bad[name], step),
                                                self._first_bad[name])

    def check_finite(self) -> None:
        """Raise NonFiniteLossError naming the metrics that first went non-finite, and the step."""
        found = [(int(s), n) for n, s in self._first_bad.items() if int(s) >= 0]
        if found:
            step = min(s for s, _ in found)
            raise NonFiniteLossError(", ".join(sorted(n for s, n in found if s == step)), step)

    def state_dict(self) -> dict[str, dict]:
        """The sums, counts and first bad steps so far (a snapshot taken mid-episode keeps them)."""
        return {"sums": {n: t.detach().cpu().clone() for n, t in self._sums.items()}, "counts": dict(self._counts),
                "first_bad": {n: t.detach().cpu().clone() for n, t in self._first_bad.items()}}

    def load_state_dict(self, state: dict[str, dict], device: torch.device | str = "cpu") -> None:
        """Continue from a :meth:`state_dict`."""
        self._sums = {n: t.to(device) for n, t in state["sums"].items()}
        self._counts = {n: int(c) for n, c in state["counts"].items()}
        self._first_bad = {n: t.to(device) for n, t in state["first_bad"].items()}

    def summary(self) -> dict[str, float]:
        """Means since the last reset (syncs with the device once), then resets."""
        self.check_finite()
        out = {n: float(s) / self._counts[n] for n, s in self._sums.items()}
        self.__init__()
        return out
