"""The real coverage of `cody markov`'s 95% intervals, simulated on the per-episode values it
measured: `python scripts/interval_coverage.py docs/results/markov-cartpole/random-actions/markov.json`.

For every figure that is a mean over episodes (next-state error, explained, history gains) of
every row and every paired difference, n values are drawn with replacement from the episodes'
own values (``episode_values`` in markov.json), the interval is formed as the command forms it
(``--trim``: the trimmed mean's Tukey-McLaughlin interval, the default; 0: the t interval of the
plain mean), and the share of trials whose interval holds the same figure of all values (their
trimmed mean, or mean) is the coverage at n. Prints a markdown table (worst cases first) and the
minimum per n and kind (an encoder's level, a reference's level, a paired difference).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cody_tools.analysis.resample import TRIM, is_mean_figure, t_coverage

KINDS = ("level", "reference", "paired")


def value_sets(doc: dict) -> list[tuple[str, str, np.ndarray]]:
    """(kind, label, values) of every mean figure with per-episode values: kind 'level' for an
    encoder's row, 'reference' for the oracle's or the actions-only row, 'paired' for a difference."""
    out = []
    for items, name in ((doc["rows"], lambda r: r["name"]), (doc["paired"], lambda p: f"{p['a']} - {p['b']}")):
        for item in items:
            kind = "paired" if "a" in item else "reference" if item["method"] == "reference" else "level"
            for key, m in item["metrics"].items():
                if m and is_mean_figure(key) and m.get("episode_values"):
                    out.append((kind, f"{name(item)}: {key}", np.asarray(m["episode_values"])))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("markov_json", nargs="+", type=Path)
    parser.add_argument("--n", default="20,30,50", help="episode counts, comma-separated")
    parser.add_argument("--trials", type=int, default=20000)
    parser.add_argument("--trim", type=float, default=TRIM, help=f"share trimmed at each end (default {TRIM}; 0: mean)")
    args = parser.parse_args()
    ns = [int(x) for x in args.n.split(",")]
    rows = []
    for path in args.markov_json:
        for kind, label, x in value_sets(json.loads(path.read_text())):
            rows.append((kind, f"{path.parent.name}/{label}", [t_coverage(x, n, args.trials, trim=args.trim) for n in ns]))
    print("| kind | figure | " + " | ".join(f"n={n}" for n in ns) + " |")
    print("|---|---|" + "---|" * len(ns))
    for kind, label, cov in sorted(rows, key=lambda r: r[2][-1])[:12]:
        print(f"| {kind} | {label} | " + " | ".join(f"{c:.3f}" for c in cov) + " |")
    for kind in KINDS:
        cov = np.array([r[2] for r in rows if r[0] == kind])
        if len(cov):
            print(f"\nminimum over {len(cov)} {kind} figures: " + ", ".join(f"n={n}: {c:.3f}" for n, c in zip(ns, cov.min(0))))


if __name__ == "__main__":
    main()
