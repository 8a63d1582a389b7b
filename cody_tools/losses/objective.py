"""What an auxiliary objective declares: its name, weight field, needs, parameters and loss.

Each module of ``cody_tools.losses`` that defines an objective exposes it as ``OBJECTIVE``;
``cody_tools.losses.OBJECTIVES`` collects them. A method (``cody_tools.methods.METHODS``) is a
list of objective names, and ``AuxiliaryModel`` loops over them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn


@dataclass(frozen=True)
class AuxInputs:
    """The tensors an objective may read, computed once per update by ``AuxiliaryModel``.

    ``z1``: online latent of the first view (gradient flows); ``z2``: target latent of the
    second view (or None); ``z_next``: target latent of the next observation; ``action``;
    ``c = psi(action)``, ``zhat1 = g(z1, c)``, ``zhat2 = g'(z2, c)``: None unless some objective
    of the method needs the dynamics (``zhat2`` also needs the second view).
    """

    z1: torch.Tensor
    z2: torch.Tensor | None
    z_next: torch.Tensor
    action: torch.Tensor
    c: torch.Tensor | None = None
    zhat1: torch.Tensor | None = None
    zhat2: torch.Tensor | None = None


@dataclass(frozen=True)
class Objective:
    """One auxiliary loss.

    Attributes:
        name: the key in method tables, metrics (``losses/<name>``) and checkpoints.
        weight_field: the TrainConfig field holding its weight, or None for a fixed
            ``default_weight``. A name that is not a TrainConfig field is refused when
            ``cody_tools.methods`` is imported (built-in objectives) or when an agent is built.
        second_view: needs ``z2``, the target encoder's latent of a second random shift.
        dynamics: needs the action encoder psi and transition model g (``c``, ``zhat1``).
        make_head: ``(latent_dim, action_embed_dim) -> module`` holding the objective's own
            parameters (trained by the auxiliary optimiser), or None when it has none.
        loss: ``(head or None, AuxInputs) -> scalar``, unweighted.
    """

    name: str
    weight_field: str | None
    second_view: bool
    dynamics: bool
    make_head: Callable[[int, int], nn.Module | None]
    loss: Callable[[nn.Module | None, AuxInputs], torch.Tensor]
    default_weight: float = 1.0
