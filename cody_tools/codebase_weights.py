"""The weights of the field's codebases (Pytorch-CoDy, CURL, SAC-AE) as cody's modules: their
pixel encoder's keys mapped onto cody's ``PixelEncoder`` (the Linear's columns permuted: they
flatten the convolution output channels-first, cody channels-last), the shapes read off the
weights, and the encoder wrapped to take cody's frames (``CodebaseEncoder``). No file is read
here: ``cody_tools.codebases`` finds and loads the files."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .envs import ObservationSpec
from .errors import CheckpointError
from .networks import PixelEncoder, conv_output_size

DOCS = "docs/external.md"
CONV_LAYERS = 4          # cody's encoder: 4 convolutions


@dataclass(frozen=True)
class Shapes:
    """What the weights say: frames stacked, the encoder's input side, filters, latent size."""

    frame_stack: int
    image_size: int
    num_filters: int
    latent_dim: int


def encoder_weights(sd: dict[str, torch.Tensor], prefix: str, where: Path) -> dict[str, torch.Tensor]:
    """Their encoder's weights (under ``prefix``) as the keys of cody's ``PixelEncoder``.

    Raises:
        CheckpointError: keys that are not theirs (naming those that did not map, and those missing).
    """
    theirs = {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
    convs = sorted({int(m[1]) for k in theirs if (m := re.fullmatch(r"convs\.(\d+)\.(weight|bias)", k))})
    expected = {f"convs.{i}.{p}" for i in range(CONV_LAYERS) for p in ("weight", "bias")} | \
        {f"{m}.{p}" for m in ("fc", "ln") for p in ("weight", "bias")}
    unmapped, missing = sorted(set(theirs) - expected), sorted(expected - set(theirs))
    if convs and len(convs) != CONV_LAYERS and not (set(theirs) - expected - {f"convs.{i}.{p}" for i in convs
                                                                               for p in ("weight", "bias")}):
        raise CheckpointError(f"{where}: its encoder has {len(convs)} convolutions, cody's has {CONV_LAYERS}")
    if unmapped or missing:
        parts = ([f"keys that did not map: {', '.join(prefix + k for k in unmapped[:6])}"] if unmapped else []) + \
            ([f"missing: {', '.join(prefix + k for k in missing[:6])}"] if missing else [])
        raise CheckpointError(f"{where}: not a Pytorch-CoDy, CURL or SAC-AE encoder layout ({'; '.join(parts)}); "
                              f"export it instead ({DOCS})")
    return theirs


def read_shapes(theirs: dict[str, torch.Tensor], where: Path) -> Shapes:
    """Frame stack, input size, filters and latent size read off the weight shapes.

    Raises:
        CheckpointError: shapes that do not chain (a Linear that does not fit the convolutions).
    """
    w0, fc, ln = theirs["convs.0.weight"], theirs["fc.weight"], theirs["ln.weight"]
    filters, channels = int(w0.shape[0]), int(w0.shape[1])
    bad = None
    if w0.ndim != 4 or tuple(w0.shape[2:]) != (3, 3) or channels % 3:
        bad = f"its first convolution is {tuple(w0.shape)}, not (filters, 3 x frames, 3, 3)"
    for i in range(1, CONV_LAYERS):
        if bad is None and tuple(theirs[f"convs.{i}.weight"].shape) != (filters, filters, 3, 3):
            bad = f"convs.{i}.weight is {tuple(theirs[f'convs.{i}.weight'].shape)}, not ({filters}, {filters}, 3, 3)"
    if bad is None and (fc.ndim != 2 or tuple(ln.shape) != (fc.shape[0],)):
        bad = f"fc.weight {tuple(fc.shape)} and ln.weight {tuple(ln.shape)} do not agree"
    side = int(round((int(fc.shape[1]) / filters) ** 0.5)) if bad is None else 0
    if bad is None and (side < 1 or filters * side * side != fc.shape[1]):
        bad = f"fc.weight takes {fc.shape[1]} features, not {filters} x S x S of the convolutions"
    if bad:
        raise CheckpointError(f"{where}: {bad}")
    size = 2 * (side + 2 * (CONV_LAYERS - 1)) + 2   # the even side of the two that give ``side``
    assert conv_output_size(size) == side
    return Shapes(channels // 3, size, filters, int(fc.shape[0]))


def to_cody(theirs: dict[str, torch.Tensor], shapes: Shapes) -> dict[str, torch.Tensor]:
    """Their encoder's weights as a cody ``PixelEncoder`` state_dict. Their Linear reads the
    convolution output flattened (C, H, W); cody's reads it (H, W, C): its columns are permuted."""
    side = conv_output_size(shapes.image_size)
    fc = theirs["fc.weight"].reshape(shapes.latent_dim, shapes.num_filters, side, side)
    out = {f"convs.{2 * i}.{p}": theirs[f"convs.{i}.{p}"] for i in range(CONV_LAYERS) for p in ("weight", "bias")}
    out.update({"head.0.weight": fc.permute(0, 2, 3, 1).reshape(shapes.latent_dim, -1).contiguous(),
                "head.0.bias": theirs["fc.bias"], "head.1.weight": theirs["ln.weight"],
                "head.1.bias": theirs["ln.bias"]})
    return out


class CodebaseEncoder(nn.Module):
    """Their encoder as cody runs it: cody's frames in (any size, at least its frame stack),
    resized to the render size they rendered at, centre-cropped to the side they fed it, then
    cody's ``PixelEncoder`` with their weights and their output activation (its ``tanh`` option,
    SAC-AE's: the same module as cody's own sac-ae encoder).

    Frozen and in eval mode. A checkpoint names it (``checkpoint_arch``: its source file and
    digest) rather than storing it, as for an external encoder.
    """

    def __init__(self, net: PixelEncoder, render_size: int, source: Path | None = None, digest: str = "") -> None:
        super().__init__()
        self.net = net.eval()
        for param in self.net.parameters():
            param.requires_grad_(False)
        self.activation, self.render_size = ("tanh" if net.tanh else "none"), render_size
        self.frame_stack, self.crop = net.obs_shape[0] // 3, net.obs_shape[-1]
        self.obs_shape, self.latent_dim = net.obs_shape, net.latent_dim
        self.source, self.digest = source, digest

    def adapt(self, obs: torch.Tensor) -> torch.Tensor:
        """cody frames (N, 3k', H, W) uint8 -> the newest k frames at render size, centre-cropped."""
        from .external import adapt_obs  # the newest frames, resized as for external encoders

        x = adapt_obs(obs, ObservationSpec(self.frame_stack, self.render_size), self.source or "the encoder")
        top = (self.render_size - self.crop) // 2
        return x[:, :, top:top + self.crop, top:top + self.crop]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.adapt(obs))   # the tanh, where there is one, is the PixelEncoder's own

    def checkpoint_arch(self) -> dict[str, Any]:
        """What policy.pt records of it: a reference to its source file, not its weights."""
        return {"type": "external", "obs_shape": [3 * self.frame_stack, self.render_size, self.render_size],
                "latent_dim": int(self.latent_dim), "sidecar": str(Path(self.source).resolve()), "digest": self.digest}


def build_encoder(theirs: dict[str, torch.Tensor], shapes: Shapes, activation: str, render_size: int,
                  source: Path | None = None, digest: str = "") -> CodebaseEncoder:
    """A ``CodebaseEncoder`` holding their encoder weights (``encoder_weights``)."""
    with torch.random.fork_rng(devices=[]):   # the init is overwritten; the global RNG stays
        net = PixelEncoder((3 * shapes.frame_stack, shapes.image_size, shapes.image_size), shapes.latent_dim,
                           shapes.num_filters, tanh=activation == "tanh")
    net.load_state_dict(to_cody(theirs, shapes))
    return CodebaseEncoder(net, render_size, source, digest)


__all__ = ["CONV_LAYERS", "CodebaseEncoder", "Shapes", "build_encoder", "encoder_weights", "read_shapes", "to_cody"]
