"""The smallest external encoder the sidecar tests export: one 16x16 convolution, latent 4."""

from __future__ import annotations

import torch
from torch import nn

TINY_META = dict(name="tiny", task="cartpole-balance", frame_stack=1, image_size=16, latent_dim=4,
                 input="float01", channel_order="rgb")


class Tiny(nn.Module):
    """One RGB frame of 16 px in, 4 features out."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 16)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.conv(obs).flatten(1)
