"""InfoNCE over in-batch negatives, the core shared by every contrastive objective."""

from __future__ import annotations

import torch
import torch.nn.functional as F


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
