"""Rollouts collected in worker processes are bit-identical to those collected in one process, and
are of the files the parent opened: a file replaced since is refused, never mixed."""

from __future__ import annotations

import hashlib
import os
import warnings
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.analysis.rollouts import (Rollouts, cache_path, collect, default_workers, encode_rollouts,
                                         episode_seeds)
from cody_tools.checkpoints import load_policy
from cody_tools.errors import CheckpointError, UsageError
from cody_tools.encoders import open_encoder
from cody_tools.viewer import BrowseConfig
from helpers import one_line_error, run_copy, save_edited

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
    digest = open_encoder(run / "encoder.pt").digest
    threads = torch.get_num_threads()  # the initializer sets torch's threads as a worker's
    try:
        with warnings.catch_warnings():  # the initializer silences warnings the parent gave
            rollouts._init_worker(run / "encoder.pt", None, digest, None)
            assert os.environ["LP_NUM_THREADS"] == "1" and "error" not in rollouts._WORKER
            monkeypatch.setenv("LP_NUM_THREADS", "3")
            rollouts._init_worker(run / "encoder.pt", None, digest, None)
        assert os.environ["LP_NUM_THREADS"] == "3"  # the user's choice stands
    finally:
        torch.set_num_threads(threads)


# files replaced while they are used (cody train rewrites encoder.pt and policy.pt at each evaluation)
def replace_with_another_version(path: Path) -> None:
    """Write another version of a run's encoder.pt or policy.pt over it by rename, as training does:
    the same file with the first weight of its encoder (and transition model) or actor shifted,
    sealed as a writer seals it."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    if path.name == "encoder.pt":
        shifted = [data["encoder"], data["extras"]["transition"]]
    else:
        shifted = [data["actor"]]
    for weights in shifted:
        key = next(k for k, v in weights.items() if v.is_floating_point())
        weights[key] = weights[key] + 0.5
    tmp = path.with_name(f".{path.name}.new")
    save_edited(data, tmp)
    os.replace(tmp, path)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_cache_key_is_the_digest_of_the_bytes_that_were_loaded(smoke_run, tmp_path):
    run = run_copy(smoke_run, tmp_path / "run")
    first_encoder, first_policy = sha256(run / "encoder.pt"), sha256(run / "policy.pt")
    source, policy = open_encoder(run), load_policy(run / "policy.pt")
    transition = torch.load(run / "encoder.pt", map_location="cpu", weights_only=True)["extras"]["transition"]
    assert (source.digest, policy.digest) == (first_encoder, first_policy)
    key = cache_path(source, policy, 2, SEED)
    assert key == cache_path(run / "encoder.pt", run / "policy.pt", 2, SEED)
    replace_with_another_version(run / "encoder.pt")
    replace_with_another_version(run / "policy.pt")
    # what was opened keeps the key of what it loaded; opened again, the new files have their own
    assert (source.digest, policy.digest) == (first_encoder, first_policy)
    assert cache_path(source, policy, 2, SEED) == key
    assert open_encoder(run).digest == sha256(run / "encoder.pt") != first_encoder
    assert cache_path(run / "encoder.pt", run / "policy.pt", 2, SEED) != key
    # and the dynamics model is the one of the bytes the encoder came from, not the file's now
    psi, g = source.dynamics()
    assert all(torch.equal(v, transition[k]) for k, v in g.state_dict().items())
    assert not all(torch.equal(v, open_encoder(run).dynamics()[1].state_dict()[k]) for k, v in g.state_dict().items())


def test_a_worker_refuses_a_file_other_than_the_one_opened(run, monkeypatch):
    from cody_tools.analysis import rollouts

    monkeypatch.setattr(rollouts, "_WORKER", {})
    threads = torch.get_num_threads()
    try:
        with warnings.catch_warnings():
            rollouts._init_worker(run / "encoder.pt", None, "0" * 64, None)
    finally:
        torch.set_num_threads(threads)
    with pytest.raises(CheckpointError) as err:
        rollouts._worker_episode(SEED, 0)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{run / 'encoder.pt'}: changed while the rollouts were collected")


@pytest.mark.slow
def test_files_replaced_after_the_parent_opened_them_are_refused_by_the_workers(smoke_run, tmp_path, monkeypatch):
    """The replacement is real: a new file renamed over the old one after collect opened both and
    before its worker processes start; they find another version and say so, nothing is cached."""
    from cody_tools.analysis import rollouts

    run = run_copy(smoke_run, tmp_path / "run")
    start_workers = rollouts._run_in_workers
    for name in ("encoder.pt", "policy.pt"):
        def replaced_first(*args, name=name):
            replace_with_another_version(run / name)
            return start_workers(*args)

        monkeypatch.setattr(rollouts, "_run_in_workers", replaced_first)
        with pytest.raises(CheckpointError) as err:
            collect(run, episodes=2, seed=SEED, policy="trained", show_progress=False, workers=2)
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith(f"{run / name}: changed while the rollouts were collected"), msg
        assert not list((run / "analysis" / "cache").glob("*.npz"))
    # opened again, the workers roll out the versions now on disk, as one process does
    monkeypatch.setattr(rollouts, "_run_in_workers", start_workers)
    parallel = collect(run, episodes=2, seed=SEED, policy="trained", show_progress=False, workers=2, use_cache=False)
    assert_same(parallel, collect(run, episodes=2, seed=SEED, policy="trained", show_progress=False, workers=1,
                                  use_cache=False))
