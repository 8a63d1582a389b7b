"""The precision a machine is fast at (#38): the CPU's bfloat16 features, the --amp warning, and
what run_info.json records. The CPU cannot be changed in a test, so the cases without the features
replace torch's two capability checks; the real machine's answer is checked against /proc/cpuinfo."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from cody_tools import device as dev
from cody_tools import train
from helpers import tiny_config


def _cpuinfo_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        pytest.skip("no /proc/cpuinfo")
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    return set(line.split(":", 1)[-1].split())


def test_cpu_features_agree_with_the_kernels_flags():
    flags = _cpuinfo_flags()
    features = dev.cpu_features()
    assert features["avx512_bf16"] == ("avx512_bf16" in flags)
    assert features["amx_tile"] == ("amx_tile" in flags)
    assert features["capability"] == torch.backends.cpu.get_cpu_capability()
    assert features["name"] == dev.device_name(torch.device("cpu"))


@pytest.mark.parametrize("avx512_bf16, amx, fast", [(False, False, False), (True, False, True),
                                                     (False, True, True), (True, True, True)])
def test_amp_warns_only_where_bfloat16_is_emulated(monkeypatch, avx512_bf16, amx, fast):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx, raising=False)
    cpu = torch.device("cpu")
    assert dev.fast_bfloat16(cpu) == fast
    warning = dev.amp_warning(cpu)
    if fast:
        assert warning is None
    else:
        assert warning.startswith("warning: --amp") and "\n" not in warning
        assert "AVX512_BF16" in warning and "slower than float32" in warning
    assert dev.fast_bfloat16(torch.device("cuda")) is True  # no CUDA call: the type decides


@pytest.mark.parametrize("capability, figure", [("AVX512", "3x slower"), ("AVX2", "9-15x slower"),
                                                ("DEFAULT", "9-15x slower")])
def test_the_warning_quotes_the_slowdown_measured_on_that_kind_of_cpu(capability, figure):
    features = {"name": "x", "capability": capability, "avx512_bf16": False, "amx_tile": False}
    warning = dev.amp_warning(torch.device("cpu"), features)
    assert figure in warning and "\n" not in warning
    assert dev.amp_warning(torch.device("cpu"), {**features, "amx_tile": True}) is None


def test_a_torch_without_the_checks_counts_as_slow(monkeypatch):
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported", raising=False)
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported", raising=False)
    assert dev.cpu_features()["avx512_bf16"] is False and not dev.fast_bfloat16(torch.device("cpu"))


@pytest.mark.slow
@pytest.mark.parametrize("amp", [False, True])
def test_run_info_records_the_precision_and_the_cpu(tmp_path, monkeypatch, capsys, amp):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    result = train(tiny_config("pixel-sac", steps=80, eval_every=80, amp=amp, tensorboard=False), tmp_path / "run")
    info = json.loads((result.run_dir / "run_info.json").read_text())
    assert info["precision"] == ("bfloat16 autocast" if amp else "float32")
    assert info["cpu"]["avx512_bf16"] is False and info["bfloat16_fast"] is False
    assert info["cpu"]["capability"] == torch.backends.cpu.get_cpu_capability()
    warned = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("warning: --amp")]
    assert len(warned) == (1 if amp else 0)
    # the config keeps what was asked: no precision chosen behind the user's back
    assert json.loads((result.run_dir / "config.json").read_text())["amp"] is amp
