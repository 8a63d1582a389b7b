"""The one place that decides the device."""

from __future__ import annotations

import os
import platform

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


def device_name(device: torch.device) -> str:
    """A readable name of the device: the GPU's name, or the CPU model and core count."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{model} ({os.cpu_count()} cores)"
