"""CURL's contrastive loss between two augmented views of the same observation."""

from __future__ import annotations

import torch
from torch import nn

from .infonce import bilinear_scores, info_nce


def curl_loss(z_anchor: torch.Tensor, z_pos: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    """InfoNCE with score z_anchor^T W z_pos; positives from the target (momentum) encoder."""
    return info_nce(bilinear_scores(z_anchor, W, z_pos.detach()))


class CurlInfoNCE(nn.Module):
    """Holds CURL's bilinear W."""

    def __init__(self, latent_dim: int) -> None:
        super().__init__()
        self.W = nn.Parameter(torch.rand(latent_dim, latent_dim))

    def forward(self, z_anchor: torch.Tensor, z_pos: torch.Tensor) -> torch.Tensor:
        return curl_loss(z_anchor, z_pos, self.W)
