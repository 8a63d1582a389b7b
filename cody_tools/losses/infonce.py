"""InfoNCE over in-batch negatives with a log-bilinear score, shared by every contrastive objective."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def info_nce(logits: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of a B x B score matrix whose diagonal holds the positives.

    Row i scores anchor i against every key; the other columns of the row are its
    negatives. Each row's max is subtracted first (the numerically stable form).
    """
    logits = logits - logits.max(dim=1, keepdim=True).values.detach()
    labels = torch.arange(logits.shape[0], device=logits.device)
    return F.cross_entropy(logits, labels)


def bilinear_scores(anchor: torch.Tensor, W: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
    """Log-bilinear scores ``anchor W keys^T``: (B, m) x (m, d) x (B, d)^T -> (B, B)."""
    return anchor @ W @ keys.T


def bilinear_info_nce(anchor: torch.Tensor, W: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
    """InfoNCE with score ``anchor_i^T W key_j``; the keys are target-side and carry no gradient."""
    return info_nce(bilinear_scores(anchor, W, keys.detach()))


class BilinearInfoNCE(nn.Module):
    """Holds the learned matrix W (anchor_dim x key_dim) of a log-bilinear InfoNCE."""

    def __init__(self, anchor_dim: int, key_dim: int) -> None:
        super().__init__()
        self.W = nn.Parameter(torch.rand(anchor_dim, key_dim))

    def forward(self, anchor: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
        return bilinear_info_nce(anchor, self.W, keys)
