"""The conjecture table: Spearman's rho and its exact permutation p against plain re-computations,
and the join of frozen-transfer finals with markov.json rows."""

from __future__ import annotations

import itertools
import json
import math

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


def _row(name: str, gain: float, error: float, digest: str | None = None) -> dict:
    metric = lambda v: {"value": v, "low": v - 0.1, "high": v + 0.1}  # noqa: E731
    return {"name": name, "method": name.split("-")[-1], "digest": digest or f"digest-{name}", "metrics": {
        "next_state_error": metric(error), "history_gain_h1": metric(9.0), "history_gain_h4": metric(gain),
        "r2_both": metric(1 - error)}}


def test_points_join_by_digest_and_take_the_longest_history():
    markov = {"rows": [_row("src-cody", 0.1, 0.5), _row("/runs/b/src-rad", 0.3, 0.7, "digest-src-rad"),
                       _row("src-curl", 0.2, 0.6)]}
    transfers = [conjecture.Transfer("src-cody", "digest-src-cody", "cody", [800.0, 700.0, 900.0]),
                 conjecture.Transfer("src-rad", "digest-src-rad", "rad", [300.0]),  # named otherwise in markov.json
                 conjecture.Transfer("src-none", "digest-other", "pixel-sac", [1.0]),
                 conjecture.Transfer("src-curl", None, "curl", [2.0])]           # the name alone never joins
    pts, unmatched = conjecture.points(transfers, markov)
    assert [(p.encoder, p.digest) for p in pts] == [("src-cody", "digest-src-cody"), ("/runs/b/src-rad", "digest-src-rad")]
    assert unmatched == ["src-curl (its digest is unknown)", "src-none", "src-curl"]
    cody = pts[0]
    assert cody.n == 3 and cody.transfer.value == pytest.approx(800.0)   # IQM of 3 seeds is their mean
    assert cody.measures["history_gain"].value == 0.1                    # h4, not h1
    assert "self_cmi" not in cody.measures                               # absent in the row: left out
    corr = {c.measure: c for c in conjecture.correlations(pts)}
    assert corr["history gain"].n == 2 and corr["history gain"].rho is None
    md = conjecture.markdown(pts, list(corr.values()), "100K")
    # two points have no ranking to test: the note counts no orderings
    assert "| src-cody | cody | 3 | 800" in md and "says nothing about why" in md and "orderings" not in md


def test_report_writes_the_conjecture_for_frozen_sources(tmp_path):
    from cody_tools.report import make_report
    from test_sweep_report import write_transfer_seed

    root = tmp_path / "runs"
    finals = {"cartpole-balance-cody": [800, 820, 780], "cartpole-balance-rad": [300, 320, 310],
              "cartpole-balance-pixel-sac": [200, 210, 190]}
    for name, values in finals.items():
        info = {"source_task": "cartpole-balance", "source_method": name.removeprefix("cartpole-balance-"),
                "source_digest": f"digest-{name}"}
        for seed, v in enumerate(values, 1):
            write_transfer_seed(root / name, seed, [(0, 10), (100_000, v)], [(0, 5), (100_000, 100)],
                                tmp_path / "src" / name, info)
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


def test_report_joins_two_external_encoders_of_one_folder_by_their_digests(tmp_path):
    import torch

    from cody_tools import runs
    from cody_tools.encoders import record_source, source_digest
    from cody_tools.external import export_encoder
    from cody_tools.report import make_report
    from test_sweep_report import rows, write_run
    from tiny_external import TINY_META, Tiny

    files = {}
    for seed, name in ((0, "a"), (1, "b")):   # one folder, one sidecar name ("tiny"), two networks
        torch.manual_seed(seed)
        files[name] = export_encoder(Tiny(), torch.rand(2, 3, 16, 16), TINY_META, tmp_path / "enc" / f"{name}.pt",
                                     format="torchscript")
    root = tmp_path / "runs"
    finals = {"a": [800, 820], "b": [300, 320]}
    for name, values in finals.items():
        for seed, v in enumerate(values, 1):
            arm = write_run(root, "cartpole-swingup", "pixel-sac", seed, [(0, 10), (100, v)],
                            folder=root / name / f"seed{seed}" / "transfer", encoder_init=str(files[name]),
                            freeze_encoder=True)
            info = {"checkpoint": str(files[name]), "source_task": "cartpole-balance",
                    "source_method": "external:tiny"}
            runs.write_json(arm.parent, runs.TRANSFER_INFO, info)
            if name == "a":
                record_source(arm, files[name])   # a's arms record its digest; b's (older folders) only its path
    # markov.json: a's row records its digest and names it by its sidecar; b's row (an older file) only its path
    markov = {"rows": [_row("a", 0.05, 0.4, source_digest(files["a"])),
                       {**_row("b", 0.2, 0.8), "digest": None, "checkpoint": str(files["b"].with_suffix(".pt"))},
                       {**_row("true state s_t (oracle)", 0.0, 0.0), "method": "reference", "digest": None}]}
    res = make_report(root, [100], tmp_path / "out", paper=False, markov=_write(tmp_path / "markov.json", markov))
    points = {r["encoder"]: r for r in rows(res.conjecture[1])}
    assert set(points) == {"a", "b"}
    assert (points["a"]["n"], float(points["a"]["transfer_iqm"])) == ("2", 810.0)
    assert (points["b"]["n"], float(points["b"]["transfer_iqm"])) == ("2", 310.0)
    md = (tmp_path / "out" / "conjecture.md").read_text()
    assert "Without a partner (no frozen transfer, or no Markov row): true state s_t (oracle)." in md
    # and the table keeps them apart: one row per encoder, not one per folder
    labels = {r["method"]: r["n_seeds"] for r in rows(res.table_csv)}
    assert labels == {"transfer[frozen external:tiny from cartpole-balance] [encoder=a]": "2",
                      "transfer[frozen external:tiny from cartpole-balance] [encoder=b]": "2"}


def _write(path, data):
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7])
def test_what_n_points_allow_is_counted_over_every_ordering(n):
    """The note under the table says what n encoders can show; re-computed with the rank-difference
    formula of Spearman's rho over every ordering of n untied ranks."""
    rhos = [abs(1 - 6 * sum((i - j) ** 2 for i, j in enumerate(p)) / (n * (n * n - 1)))
            for p in itertools.permutations(range(n))]
    share = {r: np.mean([x >= r - 1e-9 for x in rhos]) for r in set(round(x, 9) for x in rhos)}
    reach = [r for r, s in share.items() if s <= 0.05]
    rho, p = conjecture.smallest_significant_rho(n)
    if reach:
        assert rho == pytest.approx(min(reach)) and p == pytest.approx(share[min(reach)])
    else:
        assert rho == pytest.approx(1.0) and p == pytest.approx(2 / math.factorial(n)) and p > 0.05
    note = conjecture.sample_size_note(n)
    assert f"With n = {n} there are {math.factorial(n)} orderings" in note
    assert ("none reaches" in note) == (not reach)


def test_the_note_speaks_of_the_tables_n():
    pts = [conjecture.Point(f"e{i}", "cody", 3, conjecture.Estimate(100.0 * i, None, None),
                            {"next_state_error": conjecture.Estimate(float(-i), None, None)}) for i in range(6)]
    corr = conjecture.correlations(pts)
    md = conjecture.markdown(pts, corr, "100K")
    assert "With n = 6 there are 720 orderings" in md and "n = 5" not in md
