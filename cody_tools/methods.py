"""Methods as compositions of auxiliary objectives, and the module that computes them.

The table of methods is ``method_table.py`` (re-exported here).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from .config import check_objectives
from .losses import OBJECTIVES, AuxInputs
from .method_table import METHODS, MethodSpec, get_method, trained_as
from .networks import ActionEncoder, TransitionModel, soft_update

__all__ = ["METHODS", "AuxiliaryModel", "Dynamics", "MethodSpec", "get_method", "trained_as"]

check_objectives(OBJECTIVES)  # every built-in objective's weight is a field: fail at import, not in training


class Dynamics(nn.Module):
    """Action encoder psi, online transition model g and its EMA target g'."""

    def __init__(self, latent_dim: int, action_dim: int, embed_dim: int, action_hidden: int,
                 transition_hidden: int, layernorm: bool) -> None:
        super().__init__()
        self.action_encoder = ActionEncoder(action_dim, embed_dim, action_hidden, layernorm)
        self.transition = TransitionModel(latent_dim, embed_dim, transition_hidden, layernorm)
        self.transition_target = copy.deepcopy(self.transition).requires_grad_(False)


class AuxiliaryModel(nn.Module):
    """Computes a method's weighted auxiliary losses from already-encoded latents.

    The caller encodes each batch once: ``z1`` (online encoder, first view), ``z2``
    (target encoder, second view), ``z_next`` (target encoder, next observation). The model
    loops over the method's objectives (``cody_tools.losses.OBJECTIVES``); it owns psi, g, g'
    when one of them needs the dynamics, and each objective's own parameters (``heads``).
    """

    def __init__(self, spec: MethodSpec, weights: dict[str, float], latent_dim: int,
                 action_dim: int, embed_dim: int, action_hidden: int, transition_hidden: int,
                 layernorm: bool) -> None:
        super().__init__()
        # registry order, so parameters (and optimiser state) keep one order across versions
        self.objectives = tuple(o for o in OBJECTIVES if o in spec.objectives)
        self.weights = {k: float(weights[k]) for k in self.objectives}
        self.dynamics = (Dynamics(latent_dim, action_dim, embed_dim, action_hidden,
                                  transition_hidden, layernorm) if spec.uses_dynamics else None)
        self.heads = nn.ModuleDict()
        for name in self.objectives:
            head = OBJECTIVES[name].make_head(latent_dim, embed_dim)
            if head is not None:
                self.heads[name] = head

    def online_parameters(self) -> list[nn.Parameter]:
        """Every trainable parameter (targets excluded)."""
        return [p for p in self.parameters() if p.requires_grad]

    def inputs(self, z1: torch.Tensor, z2: torch.Tensor | None, z_next: torch.Tensor,
               action: torch.Tensor) -> AuxInputs:
        """The latents plus, when the dynamics exist, c = psi(a), g(z1, c) and g'(z2, c)."""
        if self.dynamics is None:
            return AuxInputs(z1, z2, z_next, action)
        c = self.dynamics.action_encoder(action)
        zhat2 = None
        if z2 is not None:
            with torch.no_grad():
                zhat2 = self.dynamics.transition_target(z2, c)
        return AuxInputs(z1, z2, z_next, action, c, self.dynamics.transition(z1, c), zhat2)

    def forward(self, z1: torch.Tensor, z2: torch.Tensor | None, z_next: torch.Tensor,
                action: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Returns (weighted total, per-objective unweighted losses)."""
        x = self.inputs(z1, z2, z_next, action)
        losses = {name: OBJECTIVES[name].loss(self.heads[name] if name in self.heads else None, x)
                  for name in self.objectives}
        total = sum(self.weights[k] * v for k, v in losses.items())
        return total, losses

    def update_targets(self, tau: float) -> None:
        """EMA step of the target transition model."""
        if self.dynamics is not None:
            soft_update(self.dynamics.transition_target, self.dynamics.transition, tau)

    def extras(self) -> dict[str, dict[str, torch.Tensor]]:
        """What encoder.pt keeps of the model: psi and g (for `cody markov`'s own-model error)."""
        if self.dynamics is None:
            return {}
        return {"action_encoder": self.dynamics.action_encoder.state_dict(),
                "transition": self.dynamics.transition.state_dict()}
