"""The 95% intervals of `cody markov` cover what they claim, simulated on the per-episode values
of the shipped comparisons (docs/metrics.md, "Intervals"; scripts/interval_coverage.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from cody_tools.analysis.markov_config import MarkovConfig
from cody_tools.analysis.resample import MIN_INTERVAL_EPISODES, TRIM, is_mean_figure, t_coverage

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
from interval_coverage import value_sets  # noqa: E402

SHIPPED = sorted((ROOT / "docs" / "results" / "markov-cartpole").glob("*/markov.json"))
DEFAULTS = MarkovConfig(checkpoints=["x"])
REQUIRED = 0.93   # what docs/metrics.md promises for a nominal 95%
TRIALS = 20_000   # as scripts/interval_coverage.py: the figures docs/metrics.md quotes


def test_the_simulation_finds_what_is_known():
    rng = np.random.default_rng(0)
    normal = rng.normal(size=100_000)
    assert t_coverage(normal, 30) == pytest.approx(0.95, abs=0.01)
    assert t_coverage(normal, 30, trim=0.1) == pytest.approx(0.95, abs=0.01)
    # skewed values at few episodes: the t interval falls short, and the simulation says so
    assert t_coverage(rng.lognormal(size=100_000), 10) < 0.88
    # one value in 50 far off: no interval of the plain mean covers (a sample without it looks
    # like any other); the trimmed mean's interval covers the trimmed mean
    far = np.where(rng.random(100_000) < 0.02, rng.normal(-15, 1, 100_000), rng.normal(0, 1, 100_000))
    assert t_coverage(far, 50) < 0.85
    assert t_coverage(far, 50, trim=TRIM) > 0.94
    assert is_mean_figure("history_gain_h4") and is_mean_figure("explained") and not is_mean_figure("self_cmi_h4")


# what docs/metrics.md ("Intervals") documents for each shipped comparison: its regressor, and
# the least coverage of a nominal 95% interval at the default 50 episodes and trim among the
# encoders' levels, the references' levels (the oracle, actions only) and the paired
# differences. The MLP's oracle errors (near 0, a long right tail) are the one shortfall.
DOCUMENTED = {"random-actions": ("ridge", {"level": REQUIRED, "reference": REQUIRED, "paired": REQUIRED}),
              "random-actions-mlp": ("mlp", {"level": REQUIRED, "reference": 0.92, "paired": REQUIRED}),
              "cody-policy": ("mlp", {"level": REQUIRED, "reference": REQUIRED, "paired": REQUIRED}),
              "cody-vs-non-pred-fp32": ("mlp", {"level": REQUIRED, "reference": 0.92, "paired": REQUIRED}),
              "five-sources": ("mlp", {"level": REQUIRED, "reference": 0.92, "paired": REQUIRED}),
              "six-sources": ("mlp", {"level": REQUIRED, "reference": 0.92, "paired": REQUIRED}),
              "seven-sources": ("mlp", {"level": REQUIRED, "reference": 0.92, "paired": REQUIRED})}


def _sets(folder: str):
    doc = json.loads((ROOT / "docs" / "results" / "markov-cartpole" / folder / "markov.json").read_text())
    assert doc["rows"][0]["model"] == DOCUMENTED[folder][0]
    return value_sets(doc)


def test_every_shipped_comparison_with_episode_values_is_documented():
    with_values = {p.parent.name for p in SHIPPED if any(m.get("episode_values") for r in json.loads(p.read_text())["rows"]
                                                         for m in r["metrics"].values() if m)}
    assert with_values == set(DOCUMENTED)


def test_the_shipped_tables_use_the_default_trim():
    for folder in DOCUMENTED:
        doc = json.loads((ROOT / "docs" / "results" / "markov-cartpole" / folder / "markov.json").read_text())
        for item in doc["rows"] + doc["paired"]:
            assert item["trim"] == DEFAULTS.trim
            for key, m in item["metrics"].items():
                if m:
                    assert m["trim"] == (DEFAULTS.trim if is_mean_figure(key) else 0.0), (folder, key)


@pytest.mark.parametrize("folder", sorted(DOCUMENTED))
def test_shipped_intervals_cover_what_the_docs_say(folder):
    floor = DOCUMENTED[folder][1]
    sets = _sets(folder)
    assert {kind for kind, _, _ in sets} == set(floor)
    cov = [(kind, label, t_coverage(x, DEFAULTS.episodes, TRIALS, trim=DEFAULTS.trim)) for kind, label, x in sets]
    short = [(label, round(c, 3)) for kind, label, c in cov if c < floor[kind]]
    assert not short, f"{folder}: below the documented coverage at {DEFAULTS.episodes} episodes: {short}"


@pytest.mark.parametrize("folder", sorted(DOCUMENTED))
def test_paired_differences_cover_from_the_minimum_episode_count(folder):
    short = [(label, round(c, 3)) for kind, label, x in _sets(folder) if kind == "paired"
             and (c := t_coverage(x, MIN_INTERVAL_EPISODES, trim=DEFAULTS.trim)) < REQUIRED]
    assert not short, f"paired differences below {REQUIRED} at {MIN_INTERVAL_EPISODES} episodes: {short}"


def test_the_plain_mean_is_what_falls_short_on_the_mlp():
    """Why the default trims: on the agent's own rollouts the t interval of the plain mean of a
    paired difference covers far less than it claims (docs/metrics.md, Intervals)."""
    worst = min(t_coverage(x, DEFAULTS.episodes) for kind, _, x in _sets("cody-policy") if kind == "paired")
    assert worst < 0.85
