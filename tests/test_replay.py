import io
from collections import deque

import numpy as np
import pytest
import torch

from cody_tools.replay import Batch, ReplayBuffer

K = 3
FRAME_SHAPE = (3, 2, 2)  # 12 bytes: the write index as three little-endian uint32
ACTION_DIM = 2


def _frame(i: int) -> np.ndarray:
    return np.frombuffer(np.array([i] * 3, "<u4").tobytes(), np.uint8).reshape(FRAME_SHAPE)


def _frame_id(frame: np.ndarray) -> int:
    return int(np.ascontiguousarray(frame).reshape(-1)[:4].view("<u4")[0])


class FakeEnv:
    """Writes episodes of random length into a buffer and records the truth.

    Item ``i`` (the i-th write) is ``_frame(i)``; ``truth[i]`` holds the frame
    stack the real env would have shown, the step in episode and the
    action/reward/discount that led to it.
    """

    def __init__(self, buf: ReplayBuffer, seed: int, max_len: int = 8, k: int = K) -> None:
        self.buf, self.k, self.max_len = buf, k, max_len
        self.rng = np.random.default_rng(seed)
        self.truth: dict[int, dict] = {}
        self.n = 0
        self.left = 0  # transitions left in the current episode
        self.frames: deque = deque(maxlen=k)

    def item(self, i: int) -> np.ndarray:
        return _frame(i)

    def run(self, items: int) -> None:
        for _ in range(items):
            item = self.item(self.n)
            if self.left == 0:
                self.left = int(self.rng.integers(1, self.max_len + 1))
                self.frames.extend([item] * self.k)
                self.buf.start_episode(item)
                record = {"step": 0}
            else:
                self.left -= 1
                self.frames.append(item)
                action = self.rng.uniform(-1, 1, ACTION_DIM).astype(np.float32)
                reward = float(self.rng.uniform(0, 1))
                discount = float(self.rng.choice([0.0, 1.0]))
                self.buf.add(action, reward, discount, item)
                step = self.truth[self.n - 1]["step"] + 1
                record = {"step": step, "action": action, "reward": reward, "discount": discount}
            record["stack"] = np.concatenate(self.frames, axis=0)
            self.truth[self.n] = record
            self.n += 1

    def valid_ids(self, ring: int) -> set[int]:
        lo = max(0, self.n - ring)
        return {
            a
            for a in range(lo, self.n)
            if self.truth[a]["step"] >= 1 and a - min(self.k, self.truth[a]["step"]) >= lo
        }


def _ring(capacity: int, k: int = K) -> int:
    return capacity + capacity // 100 + k + 1


def _check_batch_exact(env: FakeEnv, batch: Batch) -> list[int]:
    """Assert every sampled transition equals the truth; return their ids."""
    ids = [_frame_id(f) for f in batch.next_obs[:, -FRAME_SHAPE[0] :].numpy()]
    for row, a in enumerate(ids):
        t = env.truth[a]
        np.testing.assert_array_equal(batch.next_obs[row].numpy(), t["stack"])
        np.testing.assert_array_equal(batch.obs[row].numpy(), env.truth[a - 1]["stack"])
        np.testing.assert_array_equal(batch.action[row].numpy(), t["action"])
        assert batch.reward[row, 0].item() == pytest.approx(t["reward"], abs=1e-6)
        assert batch.discount[row, 0].item() == t["discount"]
    return ids


def _make(capacity: int, seed: int = 0, k: int = K) -> ReplayBuffer:
    return ReplayBuffer(capacity, FRAME_SHAPE, np.uint8, ACTION_DIM, k, seed=seed)


def test_samples_are_exact_stacks_within_episodes():
    buf = _make(1000)
    env = FakeEnv(buf, seed=1)
    env.run(300)
    assert len(buf) == len(env.valid_ids(_ring(1000)))
    batch = buf.sample(5000)
    assert batch.obs.shape == (5000, K * 3, 2, 2) and batch.obs.dtype == torch.uint8
    assert batch.next_obs.shape == batch.obs.shape
    assert batch.action.shape == (5000, ACTION_DIM) and batch.action.dtype == torch.float32
    assert batch.reward.shape == (5000, 1) and batch.discount.shape == (5000, 1)
    ids = _check_batch_exact(env, batch)
    assert set(ids) == env.valid_ids(_ring(1000))

    # First transitions of an episode: obs is K copies of the episode's first frame.
    firsts = [r for r, a in enumerate(ids) if env.truth[a]["step"] == 1]
    assert firsts
    for r in firsts[:20]:
        first = batch.obs[r, :3]
        assert all(torch.equal(batch.obs[r, 3 * j : 3 * j + 3], first) for j in range(K))


@pytest.mark.parametrize("items", [54, 55, 58, 200, 537])
def test_ring_wraparound_samples_only_present_transitions(items):
    capacity = 50
    buf = _make(capacity, seed=items)
    env = FakeEnv(buf, seed=items)
    env.run(items)
    valid = env.valid_ids(_ring(capacity))
    assert len(buf) == len(valid)
    ids = _check_batch_exact(env, buf.sample(4000))
    assert set(ids) == valid


def test_episode_longer_than_ring():
    buf = _make(20, k=2)
    env = FakeEnv(buf, seed=0, max_len=10_000, k=2)
    env.run(100)
    valid = env.valid_ids(_ring(20, k=2))
    assert len(buf) == len(valid) == _ring(20, k=2) - 2
    assert set(_check_batch_exact(env, buf.sample(2000))) == valid


def _roundtrip(state: dict) -> dict:
    f = io.BytesIO()
    torch.save(state, f)
    f.seek(0)
    return torch.load(f, weights_only=True)


def _assert_same(a: Batch, b: Batch) -> None:
    for name in ("obs", "action", "reward", "discount", "next_obs"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_state_dict_roundtrip_gives_identical_samples():
    buf = _make(50, seed=3)
    env = FakeEnv(buf, seed=3)
    env.run(130)
    buf.sample(7)  # advance the RNG so its state matters
    state = _roundtrip(buf.state_dict())
    assert sum(p.shape[0] for p in state["items"]) == _ring(50)
    assert len(state["items"]) == 2  # 130 writes into a ring of about 50: the window wraps

    same = _make(50, seed=99)
    same.load_state_dict(state)
    bigger = _make(500, seed=98)
    bigger.load_state_dict(state)
    assert len(same) == len(bigger) == len(buf)
    expected = buf.sample(64)
    _assert_same(expected, same.sample(64))
    _assert_same(expected, bigger.sample(64))

    # Further writes (continuing the open episode, then new ones) stay in lockstep.
    rng = np.random.default_rng(5)
    for i in range(40):
        action, reward = rng.uniform(-1, 1, ACTION_DIM), float(rng.uniform())
        item = _frame(1000 + i)
        for b in (buf, same):
            if i % 9 == 8:
                b.start_episode(item)
            else:
                b.add(action, reward, 1.0, item)
    _assert_same(buf.sample(64), same.sample(64))


def test_state_dict_shares_the_ring_memory_instead_of_copying_it():
    buf = _make(50, seed=3)
    FakeEnv(buf, seed=3).run(130)
    ring = buf._items
    lo, hi = ring.ctypes.data, ring.ctypes.data + ring.nbytes
    pieces = buf.state_dict()["items"]
    for piece in pieces:
        assert lo <= piece.data_ptr() and piece.data_ptr() + piece.numel() <= hi, "a copy, not a view"
    assert sum(p.untyped_storage().nbytes() for p in pieces) <= ring.nbytes


def test_loads_the_single_tensor_layout_of_version_0_1():
    buf = _make(50, seed=3)
    FakeEnv(buf, seed=3).run(130)
    state = _roundtrip(buf.state_dict())
    fields = ("items", "step_in_episode", "action", "reward", "discount")
    old = {k: torch.cat(v) if k in fields else v for k, v in state.items()}
    again = _make(50, seed=7)
    again.load_state_dict(old)
    _assert_same(buf.sample(64), again.sample(64))


@pytest.mark.parametrize("writes", [90, 260])
def test_load_into_smaller_ring_keeps_newest_wrapped_or_not(writes):
    buf = _make(100)
    env = FakeEnv(buf, seed=4)
    env.run(writes)
    small = _make(20)
    small.load_state_dict(_roundtrip(buf.state_dict()))
    valid = env.valid_ids(_ring(20))
    assert len(small) == len(valid)
    assert set(_check_batch_exact(env, small.sample(3000))) == valid


def test_state_mode_vectors():
    dim = 5
    buf = ReplayBuffer(40, (dim,), np.float32, ACTION_DIM, 1, seed=0)

    class StateEnv(FakeEnv):
        def item(self, i: int) -> np.ndarray:
            return np.full(dim, i, dtype=np.float32)

    env = StateEnv(buf, seed=2, k=1)
    env.run(100)
    batch = buf.sample(500)
    assert batch.obs.shape == (500, dim) and batch.obs.dtype == torch.float32
    ids = batch.next_obs[:, 0].long().tolist()
    assert set(ids) == env.valid_ids(_ring(40, k=1))
    for row, a in enumerate(ids):
        assert torch.all(batch.next_obs[row] == a) and torch.all(batch.obs[row] == a - 1)
        np.testing.assert_array_equal(batch.action[row].numpy(), env.truth[a]["action"])


def test_nbytes():
    big = ReplayBuffer.estimate_nbytes(100_000, (3, 84, 84), np.uint8, 6, 3)
    assert big <= 2.5e9
    assert big == pytest.approx(2.14e9, rel=0.01)
    buf = _make(200)
    per_slot = 12 + 4 + 4 * ACTION_DIM + 4 + 4
    assert buf.nbytes == _ring(200) * per_slot
    assert buf.nbytes == ReplayBuffer.estimate_nbytes(200, FRAME_SHAPE, np.uint8, ACTION_DIM, K)
    assert buf.capacity == 200


def test_errors():
    with pytest.raises(ValueError, match="capacity"):
        _make(0)
    with pytest.raises(ValueError, match="frame_stack"):
        _make(10, k=0)
    buf = _make(10)
    with pytest.raises(RuntimeError):
        buf.add(np.zeros(ACTION_DIM), 0.0, 1.0, _frame(0))
    with pytest.raises(ValueError, match="no transitions"):
        buf.sample(1)
    buf.start_episode(_frame(0))
    assert len(buf) == 0
    with pytest.raises(ValueError, match="no transitions"):
        buf.sample(1)
    with pytest.raises(ValueError, match="shape"):
        buf.add(np.zeros(ACTION_DIM), 0.0, 1.0, np.zeros((3, 3, 3), np.uint8))
    buf.add(np.zeros(ACTION_DIM), 0.0, 1.0, _frame(1))
    assert len(buf) == 1
    with pytest.raises(ValueError, match="batch_size"):
        buf.sample(0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_batches():
    buf = ReplayBuffer(50, FRAME_SHAPE, np.uint8, ACTION_DIM, K, device="cuda")
    env = FakeEnv(buf, seed=0)
    env.run(60)
    batch = buf.sample(16)
    assert batch.obs.is_cuda and batch.reward.is_cuda
    _check_batch_exact(env, Batch(**{k: v.cpu() for k, v in vars(batch).items()}))
