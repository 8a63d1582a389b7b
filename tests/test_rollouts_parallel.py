"""Rollouts collected in worker processes are bit-identical to those collected in one process."""

from __future__ import annotations

import os
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.analysis.rollouts import (Rollouts, cache_path, collect, default_workers, encode_rollouts,
                                         episode_seeds)
from cody_tools.errors import UsageError
from cody_tools.encoders import open_encoder
from cody_tools.viewer import BrowseConfig
from helpers import one_line_error, run_copy

SHIPPED = Path(__file__).resolve().parent.parent / "checkpoints" / "cartpole-balance-cody"
SEED = 7
STEPS = 10  # agent steps of the smoke run's episodes: 80 env steps at cartpole's action repeat 8


def assert_same(a: Rollouts, b: Rollouts) -> None:
    for f in fields(Rollouts):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.dtype == y.dtype and np.array_equal(x, y), f.name


def first_episodes(ro: Rollouts, n: int) -> Rollouts:
    rows = ro.episodes < n
    return Rollouts(**{f.name: getattr(ro, f.name)[rows] for f in fields(Rollouts)})


@pytest.fixture(scope="module")
def run(smoke_run, tmp_path_factory) -> Path:
    """A copy of the tiny trained run (short episodes: the tests compare every step of a few), so
    the cache the tests write stays out of the folder other tests share."""
    return run_copy(smoke_run, tmp_path_factory.mktemp("rollouts") / "run")


@pytest.fixture(scope="module")
def serial(run) -> Rollouts:
    """3 episodes of the trained policy, in this process; torch's thread count is left as it was."""
    threads = torch.get_num_threads()
    ro = collect(run, episodes=3, seed=SEED, policy="trained", use_cache=False, show_progress=False, workers=1)
    assert torch.get_num_threads() == threads
    return ro


@pytest.mark.slow
def test_two_workers_give_the_same_rollouts_and_cache(run, serial):
    assert len(serial) == 3 * STEPS and list(np.unique(serial.episodes)) == [0, 1, 2]
    parallel = collect(run, episodes=3, seed=SEED, policy="trained", show_progress=False, workers=2)
    assert_same(parallel, serial)
    # one cache entry, whose key leaves the worker count out: one process reads what two wrote
    cache = cache_path(run / "encoder.pt", run / "policy.pt", 3, SEED)
    assert sorted((run / "analysis" / "cache").iterdir()) == [cache]
    assert_same(collect(run, episodes=3, seed=SEED, policy="trained", show_progress=False, workers=1), serial)


@pytest.mark.slow
def test_an_episode_does_not_depend_on_how_many_are_collected(run, serial):
    # 3 workers for 2 episodes: capped at 2, one episode each on a fresh environment
    two = collect(run, episodes=2, seed=SEED, policy="trained", use_cache=False, show_progress=False, workers=3)
    assert_same(two, first_episodes(serial, 2))


@pytest.mark.slow
def test_re_encoding_gives_back_the_rollout_latents_exactly(run, serial):
    threads = torch.get_num_threads()
    np.testing.assert_array_equal(encode_rollouts(serial, open_encoder(run / "encoder.pt")), serial.latents)
    assert torch.get_num_threads() == threads


@pytest.mark.slow
def test_random_actions_come_from_each_episodes_own_generator(run):
    ro = collect(run, episodes=2, seed=SEED, policy="random", use_cache=False, show_progress=False, workers=2)
    low, high = -np.ones(1, dtype=np.float32), np.ones(1, dtype=np.float32)
    for k in range(2):
        rng = episode_seeds(SEED, k)[1]
        expected = np.stack([rng.uniform(low, high).astype(np.float32) for _ in range(STEPS)])
        np.testing.assert_array_equal(ro.actions[ro.episodes == k], expected)
    assert not np.array_equal(ro.qpos[ro.episodes == 0][0], ro.qpos[ro.episodes == 1][0])


def test_episode_seeds_depend_on_seed_and_episode_only():
    env_seed, rng = episode_seeds(3, 1)
    again_seed, again = episode_seeds(3, 1)
    assert env_seed == again_seed and 0 <= env_seed < 2**32
    assert rng.random() == again.random()
    assert len({episode_seeds(s, k)[0] for s in range(3) for k in range(3)}) == 9


def test_bad_worker_counts_are_refused():
    with pytest.raises(UsageError, match="workers must be at least 1.*got 0"):
        collect(SHIPPED, episodes=2, workers=0)
    with pytest.raises(UsageError, match="got -1"):
        BrowseConfig([str(SHIPPED)], workers=-1).validate()
    one_line_error(CliRunner().invoke(app, ["browse", str(SHIPPED), "--workers", "0"]), "workers", "got 0")


def test_browse_defaults_to_the_available_cores():
    assert default_workers() == len(os.sched_getaffinity(0))
    assert BrowseConfig([str(SHIPPED)]).workers == default_workers()


def test_a_worker_renders_on_one_thread_unless_told_otherwise(run, monkeypatch):
    from cody_tools.analysis import rollouts

    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    monkeypatch.setattr(rollouts, "_WORKER", {})
    threads = torch.get_num_threads()  # the initializer sets torch's threads as a worker's
    try:
        rollouts._init_worker(run / "encoder.pt", None)
        assert os.environ["LP_NUM_THREADS"] == "1"
        monkeypatch.setenv("LP_NUM_THREADS", "3")
        rollouts._init_worker(run / "encoder.pt", None)
        assert os.environ["LP_NUM_THREADS"] == "3"  # the user's choice stands
    finally:
        torch.set_num_threads(threads)
