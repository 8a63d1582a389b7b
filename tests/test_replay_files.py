"""Replay episode files (issue #38): the snapshot's replay part without frames, rebuilt exactly.

The unit tests fill a real ReplayBuffer with episodes of random frames across ring wraps; the
end-to-end tests resume tiny real training runs and compare them with runs never interrupted
past their snapshot, and with the old whole-replay snapshot format.
"""

from __future__ import annotations

import csv
import io
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from cody_tools import CheckpointError, train
from cody_tools.checkpoints import load_snapshot
from cody_tools.replay import ReplayBuffer
from cody_tools.replay_files import EpisodeStore, file_name, is_episode_state
from helpers import Interrupt, interrupt_at, save_edited, saved_replay, tiny_config

ITEM = (3, 6, 6)
ACTION_DIM = 2
K = 3
LATENT = 4


def make(capacity: int = 120, seed: int = 0, latent_dim: int = 0) -> ReplayBuffer:
    return ReplayBuffer(capacity, ITEM, np.uint8, ACTION_DIM, K, seed=seed, latent_dim=latent_dim)


def fill(buf: ReplayBuffer, store: EpisodeStore | None, writes: int, seed: int = 1,
         snapshot_every: int = 0) -> None:
    """``writes`` items of episodes of 3 to 40 steps of random frames, the last one left open;
    the store flushed after each episode start (and, every ``snapshot_every`` writes, a state
    taken and pruned, as the trainer does at a snapshot)."""
    rng = np.random.default_rng(seed)
    latent = (lambda: rng.normal(size=LATENT)) if buf.has_latents else (lambda: None)
    left = 0
    for i in range(writes):
        frame = rng.integers(0, 256, ITEM, dtype=np.uint8)
        if left == 0:
            buf.start_episode(frame, latent())
            left = int(rng.integers(3, 40))
            if store is not None:
                store.flush(buf)
        else:
            buf.add(rng.uniform(-1, 1, ACTION_DIM), float(rng.uniform()), float(rng.uniform() > 0.1), frame,
                    latent())
            left -= 1
        if store is not None and snapshot_every and (i + 1) % snapshot_every == 0:
            store.flush(buf)
            store.prune(store.state(buf))


def saved(state: dict) -> dict:
    """``state`` through torch.save and torch.load(weights_only=True), as snapshot.pt holds it."""
    out = io.BytesIO()
    torch.save(state, out)
    return torch.load(io.BytesIO(out.getvalue()), weights_only=True)


def assert_same_ring(a: ReplayBuffer, b: ReplayBuffer) -> None:
    """Same counters and, in every slot of an item present, the same arrays."""
    assert (a.n, a.oldest, a.episode_step, len(a)) == (b.n, b.oldest, b.episode_step, len(b))
    assert a._starts == b._starts
    slots = np.arange(a.oldest, a.n) % a._r
    for (name, x), y in zip(a._arrays().items(), b._arrays().values()):
        assert np.array_equal(x[slots], y[slots]), name


def assert_same_samples(a: ReplayBuffer, b: ReplayBuffer, rounds: int = 3) -> None:
    for _ in range(rounds):
        x, y = a.sample(16), b.sample(16)
        for name in ("obs", "action", "reward", "discount", "next_obs"):
            assert torch.equal(getattr(x, name), getattr(y, name)), name


@pytest.mark.parametrize("latent_dim", [0, LATENT])
def test_state_and_restore_rebuild_the_ring_exactly(tmp_path, latent_dim):
    buf, store = make(latent_dim=latent_dim), EpisodeStore(tmp_path / "replay")
    fill(buf, store, 430, snapshot_every=50)  # 430 writes into a ring of 126: it wraps 3 times
    store.flush(buf)
    buf.sample(5)  # the sampling RNG has moved
    assert 0 < buf.episode_step and buf.oldest > 0
    state = saved(store.state(buf))
    assert is_episode_state(state) and not is_episode_state(buf.state_dict())
    # the oldest file starts before the oldest item still present (evicted in part)
    assert state["files"][0]["first"] < state["oldest"] < state["files"][0]["first"] + state["files"][0]["count"]
    assert len(state["current"]["items"]) == buf.episode_step + 1

    again = make(latent_dim=latent_dim, seed=99)
    EpisodeStore(tmp_path / "replay").restore(again, state)
    reference = make(latent_dim=latent_dim, seed=98)
    reference.load_state_dict(saved(buf.state_dict()))
    assert_same_ring(buf, again)
    assert_same_ring(reference, again)
    assert_same_samples(buf, again)
    # and after further writes of both (the open episode continued, then new ones)
    fill(buf, None, 60, seed=7)
    fill(again, None, 60, seed=7)
    assert_same_ring(buf, again)
    assert_same_samples(buf, again)


def test_the_snapshot_holds_no_completed_episode_and_the_folder_stays_near_the_ring(tmp_path):
    buf, store = make(), EpisodeStore(tmp_path / "replay")
    fill(buf, store, 2000, snapshot_every=40)
    store.flush(buf)
    state = store.state(buf)
    store.prune(state)
    listed = [f["name"] for f in state["files"]]
    assert sorted(p.name for p in (tmp_path / "replay").iterdir()) == sorted(listed)
    # the files cover the ring's items from the oldest one's episode start to the open episode
    held = sum(f["count"] for f in state["files"]) + len(state["current"]["items"])
    assert buf.n - buf.oldest <= held < buf.n - buf.oldest + 40
    snapshot_frames = sum(t.numel() for k, t in state["current"].items() if k == "items")
    assert snapshot_frames == (buf.episode_step + 1) * int(np.prod(ITEM))


def test_state_refuses_completed_episodes_in_no_file(tmp_path):
    buf, store = make(), EpisodeStore(tmp_path / "replay")
    fill(buf, None, 50)
    with pytest.raises(ValueError, match="flush the store first"):
        store.state(buf)


def a_saved_store(tmp_path: Path) -> tuple[ReplayBuffer, dict]:
    buf, store = make(), EpisodeStore(tmp_path / "replay")
    fill(buf, store, 300)
    store.flush(buf)
    return buf, saved(store.state(buf))


def refused(folder: Path, state: dict, *needles: str) -> str:
    with pytest.raises(CheckpointError) as err:
        EpisodeStore(folder).restore(make(seed=5), state)
    msg = str(err.value)
    assert "\n" not in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)
    return msg


def test_a_damaged_episode_file_is_refused_naming_it(tmp_path):
    _, state = a_saved_store(tmp_path)
    path = tmp_path / "replay" / state["files"][1]["name"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    refused(tmp_path / "replay", state, str(path), "damaged", "SHA-256")


def test_a_missing_episode_file_is_refused_naming_it(tmp_path):
    _, state = a_saved_store(tmp_path)
    path = tmp_path / "replay" / state["files"][-1]["name"]
    path.unlink()
    refused(tmp_path / "replay", state, str(path), "missing", f"{state['files'][-1]['count']} replay items")


def test_an_episode_file_cut_short_is_refused_naming_it(tmp_path):
    _, state = a_saved_store(tmp_path)
    path = tmp_path / "replay" / state["files"][0]["name"]
    path.write_bytes(path.read_bytes()[:100])
    refused(tmp_path / "replay", state, str(path), "damaged")


def test_files_written_after_the_snapshot_are_never_trusted(tmp_path):
    """A run killed after writing more episode files than its last snapshot lists resumes from
    that snapshot: the later files are deleted, and written anew as the run reaches them again."""
    buf, store = make(), EpisodeStore(tmp_path / "replay")
    fill(buf, store, 200)
    store.flush(buf)
    state = saved(store.state(buf))
    twin = make(seed=5)
    twin.load_state_dict(saved(buf.state_dict()))
    fill(buf, store, 120, seed=2)  # the run goes on, writes files, and is killed
    later = {p.name for p in (tmp_path / "replay").iterdir()} - {f["name"] for f in state["files"]}
    assert later
    (tmp_path / "replay" / file_name(state["current_first"])).write_bytes(b"a file cut short by the kill")

    again, resumed = make(seed=6), EpisodeStore(tmp_path / "replay")
    resumed.restore(again, state)
    assert {p.name for p in (tmp_path / "replay").iterdir()} == {f["name"] for f in state["files"]}
    assert_same_ring(twin, again)
    # the resumed run writes the open episode's file again; a second restore reads it back
    fill(again, resumed, 120, seed=3)
    resumed.flush(again)
    third = make(seed=7)
    EpisodeStore(tmp_path / "replay").restore(third, saved(resumed.state(again)))
    assert_same_ring(again, third)
    assert_same_samples(again, third)


def test_a_state_of_another_layout_is_refused(tmp_path):
    _, state = a_saved_store(tmp_path)
    other = ReplayBuffer(120, (3, 6, 7), np.uint8, ACTION_DIM, K)
    with pytest.raises(ValueError, match="incompatible replay state"):
        EpisodeStore(tmp_path / "replay").restore(other, state)
    with pytest.raises(ValueError, match="latents saved and expected differ"):
        EpisodeStore(tmp_path / "replay").restore(make(latent_dim=LATENT), state)


# end to end: resume through the Trainer -----------------------------------------------------------
CFG = tiny_config("cody", steps=320, tensorboard=False)
VARYING = ("wall_time", "steps_per_s")  # columns that tell the machine's speed, not the run


def rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return [{k: v for k, v in r.items() if k not in VARYING} for r in csv.DictReader(f)]


def raw(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def assert_same_run(a: Path, b: Path) -> None:
    """Same train.csv rows (returns and losses), eval.csv returns, final agent and replay."""
    assert rows(a / "train.csv") == rows(b / "train.csv")
    assert rows(a / "eval.csv") == rows(b / "eval.csv")
    sa, sb = load_snapshot(a / "snapshot.pt"), load_snapshot(b / "snapshot.pt")
    torch.testing.assert_close(sa["agent"], sb["agent"], rtol=0, atol=0)
    assert_same_ring(saved_replay(a), saved_replay(b))


@pytest.fixture(scope="module")
def at_160(tmp_path_factory) -> Path:
    """A run folder trained to 160 env steps (snapshot at 160, episode files in replay/)."""
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("ref") / "run"
    train(replace(CFG, steps=160), run)
    return run


@pytest.fixture(scope="module")
def reference(at_160, tmp_path_factory) -> Path:
    """``at_160`` resumed to 320: the run never interrupted past its snapshot."""
    run = tmp_path_factory.mktemp("ref") / "run"
    shutil.copytree(at_160, run)
    train(CFG, run, resume=True)
    return run


def test_a_run_snapshots_its_replay_as_episode_files(at_160):
    snap = raw(at_160 / "snapshot.pt")
    state = snap["replay"]
    assert is_episode_state(state) and state["n"] == 160 // 8 + 3
    # two finished episodes of 11 items in files; the one begun at 160 is in the snapshot
    assert [(f["first"], f["count"]) for f in state["files"]] == [(0, 11), (11, 11)]
    assert len(state["current"]["items"]) == 1
    assert sorted(p.name for p in (at_160 / "replay").iterdir()) == [f["name"] for f in state["files"]]


def test_a_killed_run_resumes_exactly_as_one_never_interrupted(reference, tmp_path):
    run = tmp_path / "run"
    with pytest.raises(Interrupt):
        train(CFG, run, callback=interrupt_at(240))
    # the episode begun at 160 ended at 240 and was written, after the snapshot at 160
    assert load_snapshot(run / "snapshot.pt")["env_step"] == 160 and len(list((run / "replay").iterdir())) == 3
    result = train(CFG, run, resume=True)
    assert result.env_step == 320
    assert_same_run(reference, run)


def test_an_old_whole_replay_snapshot_resumes_and_continues_identically(at_160, reference, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(at_160, run)
    data, old = raw(run / "snapshot.pt"), saved_replay(run)
    save_edited({**data, "replay": old.state_dict()}, run / "snapshot.pt")  # as snapshots were written
    shutil.rmtree(run / "replay")
    assert not is_episode_state(raw(run / "snapshot.pt")["replay"])
    result = train(CFG, run, resume=True)
    assert result.env_step == 320
    assert is_episode_state(raw(run / "snapshot.pt")["replay"])
    assert_same_run(reference, run)


def test_a_resume_missing_an_episode_file_is_refused_naming_it(at_160, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(at_160, run)
    path = run / "replay" / file_name(11)
    path.unlink()
    with pytest.raises(CheckpointError) as err:
        train(CFG, run, resume=True)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg and "missing" in msg, msg
