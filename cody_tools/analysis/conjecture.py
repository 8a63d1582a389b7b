"""The paper's conjecture, put to the data: do the frozen encoders that transfer best hold the
most Markov latents on their source task?

Each frozen encoder gives one point: its transfer return on the target task (IQM over the seeds
of its new heads, with the bootstrap interval) against each of its Markov measures and state
probes from `cody markov` on the source task (value and interval). Across the points, the
Spearman rank correlation with an exact permutation p-value: with n points there are n!
orderings, so with five points a p below 0.05 needs a perfect ranking (rho = +-1, p = 2/120).
"""

from __future__ import annotations

import csv
import functools
import io
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .rl_stats import Estimate, iqm

# (key in markov.json's metrics, column title, what a Markov/sufficient latent reads)
MEASURES: tuple[tuple[str, str, str], ...] = (
    ("next_state_error", "next-state error", "low"),
    ("explained", "explained beyond actions", "high"),
    ("history_gain", "history gain", "near 0"),
    ("self_cmi", "self CMI (nats)", "near 0"),
    ("r2_both", "state probe R2", "high"),
)
MAX_EXACT = 8   # up to this many points the permutation p-value enumerates every ordering
RANDOM_ORDERINGS = 20_000   # above it, the p-value's share is taken over this many random orderings


@dataclass
class Transfer:
    """The frozen transfer seeds on one source encoder: their returns at the step."""

    name: str                          # the encoder's short name (its run folder's, a file's stem)
    digest: str | None                 # its EncoderSource.digest (None: nothing tells it)
    method: str
    finals: list[float] = field(default_factory=list)


@dataclass
class Point:
    """One frozen encoder: its transfer return and its source-task measures."""

    encoder: str                       # markov.json's row name
    method: str
    n: int                             # seeds of the new heads
    transfer: Estimate                 # IQM of the final returns, with its interval
    measures: dict[str, Estimate] = field(default_factory=dict)
    digest: str | None = None          # the encoder's digest, which joined the two


@dataclass
class Correlation:
    """Spearman's rho between transfer return and one measure over the points, and its p."""

    measure: str
    n: int
    rho: float | None
    p: float | None


def spearman(x: list[float], y: list[float]) -> tuple[float | None, float | None]:
    """Spearman's rho and its two-sided permutation p-value (exact for up to ``MAX_EXACT``
    points: the share of orderings of ``y`` with ``|rho|`` at least the observed one).
    (None, None) below 3 points or for a constant input."""
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if len(a) != len(b):
        raise ValueError(f"spearman of {len(a)} and {len(b)} values")
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None, None
    from scipy.stats import rankdata

    ra, rb = rankdata(a), rankdata(b)   # ties get their mean rank
    rho = float(np.corrcoef(ra, rb)[0, 1])
    return rho, _share_at_least(null_rhos(ra, rb), rho)


def null_rhos(ra: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """rho of ranks ``ra`` against each ordering of ranks ``rb``: every ordering up to
    ``MAX_EXACT`` points, ``RANDOM_ORDERINGS`` random ones (seeded) above."""
    if len(rb) <= MAX_EXACT:
        orderings = (rb[list(p)] for p in itertools.permutations(range(len(rb))))
    else:
        rng = np.random.default_rng(0)
        orderings = (rng.permutation(rb) for _ in range(RANDOM_ORDERINGS))
    return np.array([np.corrcoef(ra, r)[0, 1] for r in orderings])


def _share_at_least(null: np.ndarray, rho: float) -> float:
    """The two-sided permutation p: the share of the null's |rho| at least |rho|."""
    return float(np.mean(np.abs(null) >= abs(rho) - 1e-12))


def _metric(metrics: dict, key: str) -> Estimate | None:
    """A measure of a markov.json row; ``history_gain``/``self_cmi`` at the longest history."""
    if key in ("history_gain", "self_cmi"):
        names = sorted((k for k in metrics if k.startswith(key + "_h")), key=lambda k: int(k.rsplit("h", 1)[1]))
        if not names:
            return None
        key = names[-1]
    m = metrics.get(key)
    return None if m is None else Estimate(m["value"], m.get("low"), m.get("high"))


def points(transfers: list[Transfer], markov: dict) -> tuple[list[Point], list[str]]:
    """Join frozen-transfer finals with markov.json rows by the encoder's digest (a row's
    ``digest``), never by name: names differ between the two (a folder, a sidecar's stem, a
    path) and two encoders may share one.

    Args:
        transfers: the frozen transfer seeds of each source encoder.
        markov: a markov.json (``{"rows": [...]}``) of the source task, each encoder's row with
            its ``digest``.

    Returns:
        The points (named as markov.json names them), and the names of either side that have no
        partner (a transfer whose digest is unknown says so).
    """
    rows: dict[str, dict] = {}
    for r in markov.get("rows", []):
        if "metrics" in r and isinstance(r.get("digest"), str):
            rows.setdefault(r["digest"], r)
    out, unmatched = [], []
    for t in sorted(transfers, key=lambda t: (t.name, t.digest or "")):
        row = rows.get(t.digest) if t.digest else None
        if row is None:
            unmatched.append(t.name if t.digest else f"{t.name} (its digest is unknown)")
            continue
        measures = {key: est for key, _, _ in MEASURES if (est := _metric(row["metrics"], key))}
        out.append(Point(row["name"], t.method, len(t.finals), iqm(t.finals), measures, t.digest))
    joined = {t.digest for t in transfers if t.digest}
    unmatched += sorted(r["name"] for r in markov.get("rows", []) if "metrics" in r and r.get("method")
                        and r.get("digest") not in joined)
    return out, unmatched


def correlations(pts: list[Point]) -> list[Correlation]:
    """Spearman's rho of transfer IQM against each measure, over the points that have it."""
    out = []
    for key, title, _ in MEASURES:
        have = [p for p in pts if key in p.measures]
        rho, p = spearman([q.measures[key].value for q in have], [q.transfer.value for q in have])
        out.append(Correlation(title, len(have), rho, p))
    return out


def _fmt(est: Estimate | None, digits: int) -> str:
    if est is None:
        return "-"
    if est.low is None or est.high is None:
        return f"{est.value:.{digits}f}"
    return f"{est.value:.{digits}f} [{est.low:.{digits}f}, {est.high:.{digits}f}]"


NOTES = (
    "transfer: IQM over the seeds of the new heads of the final evaluation at the step, with its "
    "95% stratified bootstrap interval; the seeds vary the heads on one encoder, so the interval "
    "compares these encoders, not their methods (one source run per encoder). Measures: `cody "
    "markov` on the source task, value [95% interval over episodes] (docs/metrics.md: next-state "
    "error, explained and history gain as the trimmed means over episodes that markov.json names); history "
    "gain and self CMI at the longest history. rho: Spearman's rank correlation of the measure "
    "with the transfer IQM over the n encoders, p: its exact two-sided permutation p-value. ")
WHY = "A correlation says nothing about why (the encoders differ in method and in source budget at once)."


@functools.cache
def smallest_significant_rho(n: int, level: float = 0.05) -> tuple[float, float]:
    """For ``n`` untied points: the smallest |rho| whose exact permutation p is at most ``level``,
    and that p; the perfect ranking's |rho| (1) and p (2 / n!) when none reaches ``level``."""
    ranks = np.arange(n, dtype=np.float64)
    null = null_rhos(ranks, ranks)
    p_of = {v: _share_at_least(null, v) for v in np.unique(np.abs(null).round(12))}
    best = min((v for v, p in p_of.items() if p <= level), default=max(p_of))
    return float(best), p_of[best]


def sample_size_note(n: int) -> str:
    """What n points allow: how many orderings, the perfect ranking's p, the least rho at 5%."""
    if n < 3:
        return WHY
    if n > MAX_EXACT:
        return f"With n = {n} the p-value is estimated from {RANDOM_ORDERINGS:,} random orderings. " + WHY
    perfect = 2 / math.factorial(n)
    rho, p = smallest_significant_rho(n)
    if p > 0.05:
        reach = f"none reaches p < 0.05, a perfect ranking (rho = +-1) gives p = {perfect:.3g}"
    elif rho >= 1 - 1e-9:
        reach = f"only a perfect ranking (rho = +-1) reaches p < 0.05, at p = {perfect:.3g}"
    else:
        reach = (f"a perfect ranking gives p = {perfect:.2g}, and |rho| of at least {rho:.2f} is "
                 f"needed for p < 0.05 (p = {p:.3f})")
    return f"With n = {n} there are {math.factorial(n)} orderings: {reach}. " + WHY


def markdown(pts: list[Point], corr: list[Correlation], step_text: str) -> str:
    """The points as a table, then the rank correlations, then the notes."""
    head = ["encoder", "method", "n", f"transfer at {step_text}"] + [t for _, t, _ in MEASURES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in sorted(pts, key=lambda q: -q.transfer.value):
        cells = [p.encoder, p.method, str(p.n), _fmt(p.transfer, 0)]
        cells += [_fmt(p.measures.get(k), 3) for k, _, _ in MEASURES]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| measure | a Markov, sufficient latent reads | n | Spearman rho | p (exact) |",
              "|---|---|---|---|---|"]
    good = {t: g for _, t, g in MEASURES}
    for c in corr:
        rho = "-" if c.rho is None else f"{c.rho:+.2f}"
        p = "-" if c.p is None else f"{c.p:.3f}"
        lines.append(f"| {c.measure} | {good[c.measure]} | {c.n} | {rho} | {p} |")
    n = max((c.n for c in corr), default=0)
    return "\n".join(lines + ["", NOTES + sample_size_note(n)])


def to_csv(pts: list[Point]) -> str:
    """One row per encoder: transfer IQM and interval, then each measure with its interval."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["encoder", "method", "n", "transfer_iqm", "transfer_low", "transfer_high"]
               + [f"{k}{s}" for k, _, _ in MEASURES for s in ("", "_low", "_high")])
    for p in pts:
        row = [p.encoder, p.method, p.n, p.transfer.value, p.transfer.low, p.transfer.high]
        for k, _, _ in MEASURES:
            e = p.measures.get(k)
            row += [None, None, None] if e is None else [e.value, e.low, e.high]
        w.writerow(["" if v is None else v for v in row])
    return buf.getvalue()


def scatter_png(pts: list[Point], corr: list[Correlation], path: Path, step_text: str) -> Path:
    """One panel per measure: measure (x, interval) against transfer IQM (y, interval), one
    palette colour per method, each point labelled with its encoder."""
    from ..palette import method_color
    from .plots import new_figure, save_figure

    fig = new_figure(4.0 * len(MEASURES), 4.0)
    for i, ((key, title, good), c) in enumerate(zip(MEASURES, corr)):
        ax = fig.add_subplot(1, len(MEASURES), i + 1)
        for j, p in enumerate(q for q in pts if key in q.measures):
            m, t = p.measures[key], p.transfer
            xerr = None if m.low is None else [[m.value - m.low], [m.high - m.value]]
            yerr = None if t.low is None else [[t.value - t.low], [t.high - t.value]]
            ax.errorbar([m.value], [t.value], xerr=xerr, yerr=yerr, fmt="o", capsize=3,
                        color=method_color(p.method, j))
            ax.annotate(p.encoder.replace("cartpole-balance-", ""), (m.value, t.value), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
        rho = "n/a" if c.rho is None else f"{c.rho:+.2f}, p={c.p:.2f}"
        ax.set_title(f"{title}\n(Markov: {good}; rho {rho}, n={c.n})", fontsize=9)
        ax.set_xlabel(title, fontsize=8)
        if i == 0:
            ax.set_ylabel(f"transfer return at {step_text} (IQM, 95% CI)", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)

