"""The one place that decides the device."""

from __future__ import annotations

import os
import platform
from typing import TYPE_CHECKING

from .errors import UsageError

if TYPE_CHECKING:
    import torch


def resolve_device(name: str) -> torch.device:
    """Map ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` to a torch device.

    An unknown name is refused before torch is imported (the command line's check stays quick).

    Raises:
        UsageError: an unknown name, or CUDA asked for where none is available.
    """
    if not (name in ("auto", "cpu", "cuda") or (name.startswith("cuda:") and name[5:].isdigit())):
        raise UsageError(f"unknown device '{name}'; choose auto, cpu, cuda or cuda:N")
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise UsageError(f"device '{name}' requested but CUDA is not available; use --device cpu or auto")
    return torch.device(name)


def device_name(device: torch.device) -> str:
    """A readable name of the device: the GPU's name, or the CPU model and core count."""
    if device.type == "cuda":
        import torch

        return torch.cuda.get_device_name(device)
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{model} ({os.cpu_count()} cores)"


# torch's own checks of the CPU's bfloat16 paths (private functions: a torch without one says False).
# Not torch.ops.mkldnn._is_mkldnn_bf16_supported(): it says True on AVX-512 CPUs without BF16.
_BF16_CHECKS = {"avx512_bf16": "_is_avx512_bf16_supported", "amx_tile": "_is_amx_tile_supported"}

# measured with `cody bench --batch 64` at one thread (docs/performance.md): bfloat16 autocast
# against float32 on a 2-core Xeon with AVX-512 but without AVX512_BF16 or AMX (2026-12-16), on an
# EPYC with AVX2 only (2026-12-22) and on an EPYC with AVX512_BF16 (2026-12-22)
SLOW_BF16_NOTE = {"AVX512": "bfloat16 was about 3x slower than float32 on an AVX-512 CPU without them (2026-12-16)",
                  "AVX2": "bfloat16 was 9-15x slower than float32 on an AVX2-only CPU (2026-12-22 and 24)"}
FAST_BF16_NOTE = "2.5-3.1x faster on one with AVX512_BF16: drop --amp for float32, or keep it to match runs made with it"


def cpu_features() -> dict[str, object]:
    """The CPU's name, torch's vector capability (``AVX512``, ``AVX2``, ...) and whether it has the
    instructions that make bfloat16 fast (AVX512_BF16, AMX tiles), by torch's own checks."""
    import torch

    features: dict[str, object] = {"name": device_name(torch.device("cpu")),
                                   "capability": torch.backends.cpu.get_cpu_capability()}
    for key, fn in _BF16_CHECKS.items():
        try:
            features[key] = bool(getattr(torch.cpu, fn)())
        except (AttributeError, RuntimeError):
            features[key] = False
    return features


def fast_bfloat16(device: torch.device, features: dict[str, object] | None = None) -> bool:
    """Whether bfloat16 autocast is a fast path on ``device``: a CUDA GPU, or a CPU with
    AVX512_BF16 or AMX (``features``: ``cpu_features()``, read when not given); elsewhere it is
    emulated and several times slower than float32."""
    if device.type == "cuda":
        return True
    features = cpu_features() if features is None else features
    return bool(features["avx512_bf16"] or features["amx_tile"])


def amp_warning(device: torch.device, features: dict[str, object] | None = None) -> str | None:
    """One line for ``--amp`` on a device where bfloat16 is slow (None where it is fast);
    ``features`` as for ``fast_bfloat16``."""
    if device.type == "cuda":
        return None
    features = cpu_features() if features is None else features
    if fast_bfloat16(device, features):
        return None
    slow = SLOW_BF16_NOTE["AVX512" if str(features.get("capability", "")).startswith("AVX512") else "AVX2"]
    return (f"warning: --amp (bfloat16 autocast) on {device_name(device)}, which has neither AVX512_BF16 nor "
            f"AMX: {slow}; {FAST_BF16_NOTE}")


def precision_info(device: torch.device, amp: bool) -> dict[str, object]:
    """What run_info.json records of the arithmetic a run used: its precision, the CPU's name and
    features, and whether bfloat16 is a fast path there."""
    features = cpu_features()
    return {"precision": "bfloat16 autocast" if amp else "float32", "cpu": features,
            "bfloat16_fast": fast_bfloat16(device, features)}
