"""The one place that decides the device."""

from __future__ import annotations

import torch

from .errors import UsageError


def resolve_device(name: str) -> torch.device:
    """Map ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` to a torch device.

    Raises:
        UsageError: an unknown name, or CUDA asked for where none is available.
    """
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or (name.startswith("cuda:") and name[5:].isdigit()):
        if not torch.cuda.is_available():
            raise UsageError(f"device '{name}' requested but CUDA is not available; use --device cpu or auto")
        return torch.device(name)
    raise UsageError(f"unknown device '{name}'; choose auto, cpu, cuda or cuda:N")
