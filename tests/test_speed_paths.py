"""The fast paths keep the numbers: bf16 autocast and torch.compile against the plain update."""

from __future__ import annotations

import pytest
import torch

from cody_tools.agent import Agent
from cody_tools.config import make_config
from cody_tools.networks import PixelEncoder
from cody_tools.replay import Batch
from helpers import TINY_NETS, TINY_TOL

B, A = 16, 2


def batch() -> Batch:
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (B, 9, 84, 84), dtype=torch.uint8, generator=g)
    nxt = torch.randint(0, 256, (B, 9, 84, 84), dtype=torch.uint8, generator=g)
    return Batch(obs, torch.rand(B, A, generator=g) * 2 - 1, torch.rand(B, 1, generator=g),
                 torch.ones(B, 1), nxt)


def paired_losses(method: str, **fast) -> tuple[dict, dict]:
    """Losses of one update of a plain agent and of a fast agent with the same weights."""
    torch.manual_seed(0)
    plain = Agent(make_config("paper", method=method, **TINY_NETS), (9, 84, 84), A)
    quick = Agent(make_config("paper", method=method, **TINY_NETS, **fast), (9, 84, 84), A)
    quick.load_state_dict(plain.state_dict())
    b = batch()
    torch.manual_seed(1)
    m_plain = plain.update(b)
    torch.manual_seed(1)
    m_quick = quick.update(b)
    keys = [k for k in m_plain if k.startswith("losses/")]
    return {k: float(m_plain[k]) for k in keys}, {k: float(m_quick[k]) for k in keys}


# bfloat16 keeps about 3 significant digits: losses agree to 5% (or 0.05 absolute near 0)
AMP_RTOL, AMP_ATOL = 5e-2, 5e-2


@pytest.mark.parametrize("method", ["cody", "curl", "pixel-sac"])
def test_amp_losses_match_plain_path(method):
    plain, amp = paired_losses(method, amp=True)
    assert plain.keys() == amp.keys() and plain
    for k in plain:
        assert amp[k] == pytest.approx(plain[k], rel=AMP_RTOL, abs=AMP_ATOL), k
    # and it really ran in bfloat16: the values are not bit-identical
    assert any(amp[k] != plain[k] for k in plain)


def test_channels_last_encoder_equals_plain_convolution():
    torch.manual_seed(0)
    enc = PixelEncoder((9, 84, 84), latent_dim=16, num_filters=8)
    obs = torch.randint(0, 256, (4, 9, 84, 84), dtype=torch.uint8)
    # the same network written out plainly: NCHW, pixels / 255, (C, H, W) flatten reordered
    x = obs.float() / 255.0
    for layer in enc.convs:
        x = layer(x.contiguous())
    flat = x.permute(0, 2, 3, 1).reshape(4, -1)
    torch.testing.assert_close(enc(obs), enc.head(flat), rtol=TINY_TOL, atol=TINY_TOL)  # other memory layouts, other sums


@pytest.mark.slow
def test_compiled_losses_match_plain_path():
    plain, compiled = paired_losses("cody", compile=True)
    for k in plain:
        # compiled kernels fuse and reorder the float32 sums of the tiny nets
        assert compiled[k] == pytest.approx(plain[k], rel=TINY_TOL, abs=TINY_TOL), k
