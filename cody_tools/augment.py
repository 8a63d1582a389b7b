"""Image augmentation: random shift (DrQ-style pad-and-crop), batched.

``random_shift`` equals replicate-padding each image by ``pad`` pixels and
cropping a random ``H x W`` window, but never materialises the padded batch:
each output pixel reads the input at a clamped, shifted row and column, via
one ``torch.gather`` over the flattened pixels (works for uint8, any device).
"""

from __future__ import annotations

import torch

__all__ = ["random_shift", "random_shift_with"]


def _check_batch(obs: torch.Tensor) -> None:
    if obs.dim() != 4:
        raise ValueError(f"obs must have shape (B, C, H, W), got {tuple(obs.shape)}")


def _as_shift(shift: torch.Tensor, batch: int, device: torch.device, name: str) -> torch.Tensor:
    shift = torch.as_tensor(shift)
    if shift.shape != (batch,):
        raise ValueError(f"{name} must have shape ({batch},), got {tuple(shift.shape)}")
    if shift.dtype.is_floating_point or shift.dtype.is_complex or shift.dtype == torch.bool:
        raise ValueError(f"{name} must be an integer tensor, got {shift.dtype}")
    return shift.to(device=device, dtype=torch.long)


def random_shift_with(obs: torch.Tensor, dy: torch.Tensor, dx: torch.Tensor) -> torch.Tensor:
    """Shift each image by explicit integer offsets, replicating edge pixels.

    ``out[b, c, i, j] = obs[b, c, clamp(i + dy[b]), clamp(j + dx[b])]``, with
    rows clamped to ``[0, H-1]`` and columns to ``[0, W-1]``: the same as
    edge-padding by ``p`` and cropping at offset ``(p + dy, p + dx)``.

    Args:
        obs: ``(B, C, H, W)`` tensor of any dtype, on any device.
        dy: ``(B,)`` integer row shifts.
        dx: ``(B,)`` integer column shifts.

    Returns:
        A new tensor with the shape, dtype and device of ``obs``.

    Raises:
        ValueError: On a wrong shape or a non-integer shift.
    """
    _check_batch(obs)
    b, c, h, w = obs.shape
    dy = _as_shift(dy, b, obs.device, "dy")
    dx = _as_shift(dx, b, obs.device, "dx")
    rows = (torch.arange(h, device=obs.device) + dy[:, None]).clamp_(0, h - 1)  # (B, H)
    cols = (torch.arange(w, device=obs.device) + dx[:, None]).clamp_(0, w - 1)  # (B, W)
    # One flat gather over H*W; the index is shared by (broadcast over) channels.
    flat = (rows[:, :, None] * w + cols[:, None, :]).view(b, 1, h * w).expand(b, c, h * w)
    return obs.reshape(b, c, h * w).gather(2, flat).view(b, c, h, w)


def random_shift(
    obs: torch.Tensor,
    pad: int = 4,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Shift each image by a random offset in ``{-pad, ..., pad}`` per axis.

    All channels of one sample (e.g. its stacked frames) share the shift;
    samples get independent shifts.

    Args:
        obs: ``(B, C, H, W)`` tensor of any dtype (uint8 expected), any device.
        pad: Maximum absolute shift, >= 0.
        generator: Optional torch generator; its device is used for drawing
            and the shifts are moved to ``obs.device``.

    Returns:
        A new tensor with the shape, dtype and device of ``obs``.

    Raises:
        ValueError: If ``pad`` is negative or ``obs`` is not 4-D.
    """
    if int(pad) != pad or pad < 0:
        raise ValueError(f"pad must be an integer >= 0, got {pad!r}")
    _check_batch(obs)
    draw_device = generator.device if generator is not None else obs.device
    shifts = torch.randint(
        -int(pad), int(pad) + 1, (2, obs.shape[0]), generator=generator, device=draw_device
    ).to(obs.device)
    return random_shift_with(obs, shifts[0], shifts[1])
