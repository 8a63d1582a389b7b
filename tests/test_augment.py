import numpy as np
import pytest
import torch

from cody_tools.augment import random_shift, random_shift_with


def _reference_shift(obs: np.ndarray, dy: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Plain recomputation: edge-pad each sample, then crop at the shifted offset."""
    _, _, h, w = obs.shape
    pad = int(max(np.abs(dy).max(), np.abs(dx).max(), 0))
    out = np.empty_like(obs)
    for i in range(obs.shape[0]):
        padded = np.pad(obs[i], ((0, 0), (pad, pad), (pad, pad)), mode="edge")
        top, left = pad + dy[i], pad + dx[i]
        out[i] = padded[:, top : top + h, left : left + w]
    return out


def _unique_image(batch: int, channels: int = 3, size: int = 16) -> torch.Tensor:
    """uint8 images whose pixel values are unique within a channel (16*16 = 256)."""
    base = torch.arange(size * size, dtype=torch.int64).view(1, 1, size, size)
    chans = (base + 37 * torch.arange(channels).view(1, channels, 1, 1)) % 256
    return chans.expand(batch, channels, size, size).to(torch.uint8).contiguous()


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_explicit_shift_matches_pad_and_crop(dtype):
    gen = np.random.default_rng(0)
    obs = gen.integers(0, 256, size=(7, 9, 12, 10)).astype(np.uint8)
    dy = gen.integers(-4, 5, size=7)
    dx = gen.integers(-4, 5, size=7)
    dy[0], dx[0] = 11, -13  # beyond the image: clamps like a wide edge pad
    expected = _reference_shift(obs, dy, dx)
    x = torch.from_numpy(obs).to(dtype)
    out = random_shift_with(x, torch.from_numpy(dy), torch.from_numpy(dx))
    assert out.dtype == dtype and out.shape == obs.shape
    np.testing.assert_array_equal(out.to(torch.uint8).numpy(), expected)


def test_zero_shift_is_identity():
    obs = torch.randint(0, 256, (4, 9, 20, 20), dtype=torch.uint8)
    zeros = torch.zeros(4, dtype=torch.long)
    assert torch.equal(random_shift_with(obs, zeros, zeros), obs)
    assert torch.equal(random_shift(obs, pad=0), obs)


def test_same_shift_for_all_channels_and_varied_across_samples():
    pad, batch = 4, 64
    frame = _unique_image(batch)
    obs = torch.cat([frame, frame, frame], dim=1)  # 3 identical stacked frames
    out = random_shift(obs, pad=pad, generator=torch.Generator().manual_seed(0))
    assert torch.equal(out[:, 0:3], out[:, 3:6]) and torch.equal(out[:, 3:6], out[:, 6:9])

    # The centre pixel is never clamped for |shift| <= pad, so it reveals the shift.
    centre = 8
    value = out[:, 0, centre, centre].long()
    row, col = value // 16, value % 16
    dy, dx = row - centre, col - centre
    assert dy.abs().max() <= pad and dx.abs().max() <= pad
    assert torch.equal(out, random_shift_with(obs, dy, dx))
    assert len(set(zip(dy.tolist(), dx.tolist()))) >= 2


def test_generator_reproducible_and_dtype_preserved():
    obs = torch.rand(8, 6, 16, 16)
    a = random_shift(obs, generator=torch.Generator().manual_seed(3))
    b = random_shift(obs, generator=torch.Generator().manual_seed(3))
    assert a.dtype == torch.float32 and a.device == obs.device and a.shape == obs.shape
    assert torch.equal(a, b)


def test_rejects_bad_input():
    obs = torch.zeros(2, 3, 16, 16, dtype=torch.uint8)
    with pytest.raises(ValueError, match="pad"):
        random_shift(obs, pad=-1)
    with pytest.raises(ValueError, match="B, C, H, W"):
        random_shift(obs[0])
    with pytest.raises(ValueError, match="dy"):
        random_shift_with(obs, torch.zeros(3, dtype=torch.long), torch.zeros(2, dtype=torch.long))
    with pytest.raises(ValueError, match="integer"):
        random_shift_with(obs, torch.zeros(2), torch.zeros(2, dtype=torch.long))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_device_preserved():
    obs = torch.randint(0, 256, (4, 9, 16, 16), dtype=torch.uint8, device="cuda")
    out = random_shift(obs, generator=torch.Generator().manual_seed(0))
    assert out.device == obs.device and out.dtype == torch.uint8
    cpu = random_shift(obs.cpu(), generator=torch.Generator().manual_seed(0))
    assert torch.equal(out.cpu(), cpu)
