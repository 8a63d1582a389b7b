"""The conjecture table: Spearman's rho and its exact permutation p against plain re-computations,
and the join of frozen-transfer finals with markov.json rows."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from scipy import stats

from cody_tools.analysis import conjecture
from cody_tools.errors import UsageError


@pytest.mark.parametrize("x, y", [([1, 2, 3, 4, 5], [2, 1, 4, 3, 5]), ([0.3, 0.1, 0.2, 0.9], [5, 7, 6, 1]),
                                  ([1, 2, 2, 3, 4], [1, 3, 2, 5, 4])])
def test_spearman_rho_is_scipys_and_p_counts_orderings(x, y):
    rho, p = conjecture.spearman(x, y)
    assert rho == pytest.approx(stats.spearmanr(x, y).statistic)
    # plain re-computation: the share of all orderings of y at least as extreme
    ry = stats.rankdata(y)
    perms = [abs(stats.spearmanr(stats.rankdata(x), ry[list(o)]).statistic)
             for o in itertools.permutations(range(len(y)))]
    assert p == pytest.approx(np.mean(np.array(perms) >= abs(rho) - 1e-12))


def test_five_points_reach_p_below_005_only_with_a_perfect_ranking():
    assert conjecture.spearman([1, 2, 3, 4, 5], [10, 20, 30, 40, 50]) == pytest.approx((1.0, 2 / 120))
    rho, p = conjecture.spearman([1, 2, 3, 4, 5], [10, 20, 30, 50, 40])
    assert rho == pytest.approx(0.9) and p > 0.05
    assert conjecture.spearman([1, 2], [3, 4]) == (None, None)       # too few points
    assert conjecture.spearman([1, 1, 1], [3, 4, 5]) == (None, None)  # a constant measure


def _row(name: str, gain: float, error: float) -> dict:
    metric = lambda v: {"value": v, "low": v - 0.1, "high": v + 0.1}  # noqa: E731
    return {"name": name, "method": name.split("-")[-1], "metrics": {
        "next_state_error": metric(error), "history_gain_h1": metric(9.0), "history_gain_h4": metric(gain),
        "r2_both": metric(1 - error)}}


def test_points_join_by_encoder_name_and_take_the_longest_history():
    markov = {"rows": [_row("src-cody", 0.1, 0.5), _row("src-rad", 0.3, 0.7), _row("src-curl", 0.2, 0.6)]}
    transfers = {"src-cody": ("cody", [800.0, 700.0, 900.0]), "src-rad": ("rad", [300.0]),
                 "src-none": ("pixel-sac", [1.0])}
    pts, unmatched = conjecture.points(transfers, markov)
    assert [p.encoder for p in pts] == ["src-cody", "src-rad"]
    assert unmatched == ["src-none", "src-curl"]
    cody = pts[0]
    assert cody.n == 3 and cody.transfer.value == pytest.approx(800.0)   # IQM of 3 seeds is their mean
    assert cody.measures["history_gain"].value == 0.1                    # h4, not h1
    assert "self_cmi" not in cody.measures                               # absent in the row: left out
    corr = {c.measure: c for c in conjecture.correlations(pts)}
    assert corr["history gain"].n == 2 and corr["history gain"].rho is None
    md = conjecture.markdown(pts, list(corr.values()), "100K")
    assert "| src-cody | cody | 3 | 800" in md and "only a perfect ranking" in md


def test_report_writes_the_conjecture_for_frozen_sources(tmp_path):
    from cody_tools.report import make_report
    from test_sweep_report import write_transfer_seed

    root = tmp_path / "runs"
    finals = {"cartpole-balance-cody": [800, 820, 780], "cartpole-balance-rad": [300, 320, 310],
              "cartpole-balance-pixel-sac": [200, 210, 190]}
    for name, values in finals.items():
        for seed, v in enumerate(values, 1):
            write_transfer_seed(root / name, seed, [(0, 10), (100_000, v)], [(0, 5), (100_000, 100)],
                                tmp_path / "src" / name, None)
    markov = {"rows": [_row("cartpole-balance-cody", 0.05, 0.4), _row("cartpole-balance-rad", 0.1, 0.6),
                       _row("cartpole-balance-pixel-sac", 0.2, 0.8)]}
    (tmp_path / "markov.json").write_text(json.dumps(markov))
    res = make_report(root, [100_000], tmp_path / "out", markov=tmp_path / "markov.json")
    assert sorted(p.name for p in res.conjecture) == ["conjecture.csv", "conjecture.md", "conjecture.png"]
    md = (tmp_path / "out" / "conjecture.md").read_text()
    assert "| next-state error | low | 3 | -1.00 | 0.333 |" in md    # more held, better transfer: 3! = 6 orderings
    with pytest.raises(UsageError, match="none of its encoders"):
        make_report(root, [100_000], tmp_path / "o2", markov=_write(tmp_path / "m2.json", {"rows": [_row("x", 0, 0)]}))
    with pytest.raises(UsageError, match="--markov: no such file or folder"):
        make_report(root, [100_000], tmp_path / "o3", markov=tmp_path / "missing.json")


def _write(path, data):
    path.write_text(json.dumps(data))
    return path
