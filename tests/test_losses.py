"""Auxiliary losses against plain re-computations that loop over the batch."""

from __future__ import annotations

import math

import pytest
import torch

from cody_tools.losses import (
    CurlInfoNCE, MultiViewInfoNCE, TemporalInfoNCE, bilinear_scores, curl_loss, info_nce,
    mvmi_loss, prediction_loss, tmi_loss,
)

B, D, N = 6, 5, 3


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _randn(*shape: int, seed: int) -> torch.Tensor:
    return torch.randn(*shape, generator=_gen(seed), dtype=torch.float64)


# plain references ----------------------------------------------------------------------
def ref_scores(anchors: torch.Tensor, W: torch.Tensor, keys: torch.Tensor) -> list[list[float]]:
    """s_ij = m_i^T W k_j with explicit sums."""
    m, w, k = anchors.tolist(), W.tolist(), keys.tolist()
    out = []
    for mi in m:
        row = []
        for kj in k:
            row.append(sum(mi[a] * w[a][b] * kj[b] for a in range(len(mi)) for b in range(len(kj))))
        out.append(row)
    return out


def ref_info_nce(scores: list[list[float]]) -> float:
    """Mean over rows of -log(exp(s_ii) / sum_j exp(s_ij)), with a stable log-sum-exp."""
    total = 0.0
    for i, row in enumerate(scores):
        top = max(row)
        lse = top + math.log(sum(math.exp(s - top) for s in row))
        total += lse - row[i]
    return total / len(scores)


def ref_pred(zhat: torch.Tensor, z_next: torch.Tensor) -> float:
    a, b = zhat.tolist(), z_next.tolist()
    sq = [(b[i][k] - a[i][k]) ** 2 for i in range(len(a)) for k in range(len(a[0]))]
    return sum(sq) / len(sq)


def close(actual: torch.Tensor, expected: float, **tol) -> None:
    torch.testing.assert_close(actual, torch.tensor(expected, dtype=actual.dtype), **tol)


# values ---------------------------------------------------------------------------------
def test_bilinear_scores_match_loops():
    m, W, k = _randn(B, D + N, seed=1), _randn(D + N, D, seed=2), _randn(B, D, seed=3)
    torch.testing.assert_close(bilinear_scores(m, W, k), torch.tensor(ref_scores(m, W, k), dtype=torch.float64))


def test_info_nce_matches_loops():
    logits = _randn(B, B, seed=4) * 3
    close(info_nce(logits), ref_info_nce(logits.tolist()))


def test_info_nce_positives_are_the_diagonal():
    # a dominant diagonal gives ~0 loss; moving the dominant entries off it gives a large loss
    strong = torch.eye(B, dtype=torch.float64) * 50
    assert info_nce(strong).item() < 1e-12
    assert info_nce(strong.roll(1, dims=1)).item() > 49


def test_tmi_loss_matches_loops():
    z, c, zn = _randn(B, D, seed=5), _randn(B, N, seed=6), _randn(B, D, seed=7)
    W1 = _randn(D + N, D, seed=8)
    anchors = torch.cat([z, c], dim=1)  # m(z, c): z first, then c
    close(tmi_loss(z, c, zn, W1), ref_info_nce(ref_scores(anchors, W1, zn)))


def test_tmi_loss_concatenates_z_before_c():
    z, c, zn = _randn(B, D, seed=5), _randn(B, N, seed=6), _randn(B, D, seed=7)
    W1 = _randn(D + N, D, seed=8)
    swapped = ref_info_nce(ref_scores(torch.cat([c, z], dim=1), W1, zn))
    assert abs(tmi_loss(z, c, zn, W1).item() - swapped) > 1e-6


def test_mvmi_loss_matches_loops():
    z1, z2, W2 = _randn(B, D, seed=9), _randn(B, D, seed=10), _randn(D, D, seed=11)
    close(mvmi_loss(z1, z2, W2), ref_info_nce(ref_scores(z1, W2, z2)))


def test_mvmi_loss_is_not_symmetric_in_its_views():
    # the score is zhat1^T W2 zhat2, not zhat2^T W2 zhat1
    z1, z2, W2 = _randn(B, D, seed=9), _randn(B, D, seed=10), _randn(D, D, seed=11)
    assert abs(mvmi_loss(z1, z2, W2).item() - ref_info_nce(ref_scores(z2, W2, z1))) > 1e-6


def test_curl_loss_matches_loops():
    za, zp, W = _randn(B, D, seed=12), _randn(B, D, seed=13), _randn(D, D, seed=14)
    close(curl_loss(za, zp, W), ref_info_nce(ref_scores(za, W, zp)))


def test_prediction_loss_is_mean_over_batch_and_dims():
    zhat, zn = _randn(B, D, seed=15), _randn(B, D, seed=16)
    close(prediction_loss(zhat, zn), ref_pred(zhat, zn))
    # not a sum over dims, nor a norm
    assert prediction_loss(zhat, zn).item() == pytest.approx(((zn - zhat) ** 2).sum(1).mean().item() / D)


def test_modules_hold_correctly_shaped_W_and_match_functions():
    z, c, zn = _randn(B, D, seed=5).float(), _randn(B, N, seed=6).float(), _randn(B, D, seed=7).float()
    tmi, mv, cu = TemporalInfoNCE(D, N), MultiViewInfoNCE(D), CurlInfoNCE(D)
    assert tmi.W.shape == (D + N, D) and mv.W.shape == (D, D) and cu.W.shape == (D, D)
    torch.testing.assert_close(tmi(z, c, zn), tmi_loss(z, c, zn, tmi.W))
    torch.testing.assert_close(mv(z, zn), mvmi_loss(z, zn, mv.W))
    torch.testing.assert_close(cu(z, zn), curl_loss(z, zn, cu.W))


# numerical stability ----------------------------------------------------------------------
def test_info_nce_invariant_to_per_row_constant():
    logits = _randn(B, B, seed=17)
    shift = _randn(B, 1, seed=18) * 100
    torch.testing.assert_close(info_nce(logits + shift), info_nce(logits))


def test_info_nce_finite_for_huge_logits():
    base = _randn(B, B, seed=19).float()
    huge = base + 1e4  # exp(1e4) overflows even float64
    assert torch.isinf(torch.exp(huge.double())).all()
    out = info_nce(huge)
    assert torch.isfinite(out)
    # equal to the shifted version (float32 rounding of base + 1e4 is ~1e-3)
    torch.testing.assert_close(out, info_nce(base), atol=5e-3, rtol=0)


def test_info_nce_finite_for_huge_spread():
    logits = (_randn(B, B, seed=20) * 1e4).float()
    out = info_nce(logits)
    assert torch.isfinite(out)
    close(out, ref_info_nce(logits.double().tolist()), rtol=1e-5, atol=1e-2)


# gradients ----------------------------------------------------------------------------------
def test_info_nce_gradient_is_softmax_minus_onehot():
    logits = _randn(B, B, seed=21).requires_grad_(True)
    info_nce(logits).backward()
    rows = logits.detach().tolist()
    expected = []
    for i, row in enumerate(rows):
        denom = sum(math.exp(s) for s in row)
        expected.append([(math.exp(s) / denom - (1.0 if j == i else 0.0)) / B for j, s in enumerate(row)])
    torch.testing.assert_close(logits.grad, torch.tensor(expected, dtype=torch.float64))


def _leaf(t: torch.Tensor) -> torch.Tensor:
    return t.clone().requires_grad_(True)


def _has_grad(t: torch.Tensor) -> bool:
    return t.grad is not None and bool(t.grad.abs().sum() > 0)


def _no_grad(t: torch.Tensor) -> bool:
    return t.grad is None or bool((t.grad == 0).all())


def test_tmi_gradient_flows_to_online_side_only():
    z, c, zn, W1 = (_leaf(_randn(B, D, seed=5)), _leaf(_randn(B, N, seed=6)),
                    _leaf(_randn(B, D, seed=7)), _leaf(_randn(D + N, D, seed=8)))
    tmi_loss(z, c, zn, W1).backward()
    assert _has_grad(z) and _has_grad(c) and _has_grad(W1)
    assert _no_grad(zn)


def test_mvmi_gradient_flows_to_online_side_only():
    z1, z2, W2 = _leaf(_randn(B, D, seed=9)), _leaf(_randn(B, D, seed=10)), _leaf(_randn(D, D, seed=11))
    mvmi_loss(z1, z2, W2).backward()
    assert _has_grad(z1) and _has_grad(W2)
    assert _no_grad(z2)


def test_curl_gradient_flows_to_anchor_only():
    za, zp, W = _leaf(_randn(B, D, seed=12)), _leaf(_randn(B, D, seed=13)), _leaf(_randn(D, D, seed=14))
    curl_loss(za, zp, W).backward()
    assert _has_grad(za) and _has_grad(W)
    assert _no_grad(zp)


def test_prediction_gradient_flows_to_prediction_only():
    zhat, zn = _leaf(_randn(B, D, seed=15)), _leaf(_randn(B, D, seed=16))
    prediction_loss(zhat, zn).backward()
    assert _no_grad(zn)
    # d/dzhat mean((zn - zhat)^2) = 2 (zhat - zn) / (B D)
    torch.testing.assert_close(zhat.grad, 2 * (zhat - zn).detach() / (B * D))
