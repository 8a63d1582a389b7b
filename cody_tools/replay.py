"""Frame-once replay buffer.

Each environment step's ``item`` (a frame for pixels, a state vector otherwise)
is written once into a ring. Stacks of ``frame_stack`` items are assembled at
sampling time and never cross an episode start: at an episode's first steps
the first item is repeated, exactly like the environment's frame stack.

Indices are *absolute* write positions ``a`` (slot ``a % R``). A transition is
named by the absolute index of its next item; the items present are
``[max(0, n - R), n)`` where ``n`` counts all writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np
import torch

__all__ = ["Batch", "ReplayBuffer"]


@dataclass
class Batch:
    """A batch of transitions as torch tensors.

    Attributes:
        obs: uint8 ``(B, k*C, H, W)`` (pixels) or float32 ``(B, k*D)`` (state).
        action: float32 ``(B, A)``.
        reward: float32 ``(B, 1)``.
        discount: float32 ``(B, 1)``.
        next_obs: Like ``obs``, one step later.
    """

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    discount: torch.Tensor
    next_obs: torch.Tensor
    latent: bool = False  # obs and next_obs are cached encoder latents (B, d), not observations


def _check_min(name: str, value: int, minimum: int) -> None:
    if int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _ring_size(capacity: int, frame_stack: int) -> int:
    # Slack: ~1% for episodes' first items (not transitions) plus one stack.
    return capacity + capacity // 100 + frame_stack + 1


class ReplayBuffer:
    """Ring buffer that stores each step's item once and stacks on sampling.

    Typical use::

        buf.start_episode(step.item)             # after env.reset()
        buf.add(action, step.reward, step.discount, step.item)  # after env.step()
        batch = buf.sample(256)
    """

    def __init__(
        self,
        capacity: int,
        item_shape: tuple[int, ...],
        item_dtype: Any,
        action_dim: int,
        frame_stack: int,
        *,
        device: str | torch.device = "cpu",
        seed: int = 0,
        latent_dim: int = 0,
    ) -> None:
        """Allocate the ring (``np.empty``: untouched pages cost no memory).

        Args:
            capacity: Nominal number of transitions kept, >= 1.
            item_shape: Shape of one item, e.g. ``(3, 84, 84)`` or ``(D,)``.
            item_dtype: Item dtype, e.g. ``np.uint8`` or ``np.float32``.
            action_dim: Action dimensions, >= 1.
            frame_stack: Items per observation ``k``, >= 1.
            device: Torch device that sampled batches are moved to.
            seed: Seed of the buffer's own numpy Generator (sampling).
            latent_dim: > 0 keeps, beside each item, the latent of the stacked observation that
                ends at it (a frozen encoder's output, given to ``start_episode`` and ``add``);
                ``sample`` then returns latents instead of observations.

        Raises:
            ValueError: For an out-of-range argument.
        """
        _check_min("capacity", capacity, 1)
        _check_min("frame_stack", frame_stack, 1)
        _check_min("action_dim", action_dim, 1)
        self._capacity = int(capacity)
        self._item_shape = tuple(int(d) for d in item_shape)
        if not self._item_shape or min(self._item_shape) < 1:
            raise ValueError(f"item_shape must be non-empty and positive, got {item_shape!r}")
        self._item_dtype = np.dtype(item_dtype)
        self._action_dim = int(action_dim)
        self._k = int(frame_stack)
        self._device = torch.device(device)
        self._rng = np.random.default_rng(seed)

        r = _ring_size(self._capacity, self._k)
        self._r = r
        self._items = np.empty((r, *self._item_shape), dtype=self._item_dtype)
        self._step = np.empty((r,), dtype=np.int32)
        self._action = np.empty((r, self._action_dim), dtype=np.float32)
        self._reward = np.empty((r,), dtype=np.float32)
        self._discount = np.empty((r,), dtype=np.float32)
        self._latent = np.empty((r, int(latent_dim)), dtype=np.float32) if latent_dim > 0 else None

        self._n = 0  # absolute write counter
        self._first = 0  # oldest absolute index ever held (> 0 only after a load)
        self._episode_step = -1  # step in episode of the last write; -1: no episode
        self._starts = 0  # episode-first items among those present

    # ---- sizes ------------------------------------------------------------

    @staticmethod
    def estimate_nbytes(
        capacity: int,
        item_shape: tuple[int, ...],
        item_dtype: Any,
        action_dim: int,
        frame_stack: int,
    ) -> int:
        """Bytes a buffer with these settings allocates, without allocating it."""
        r = _ring_size(int(capacity), int(frame_stack))
        item = int(np.prod(item_shape)) * np.dtype(item_dtype).itemsize
        per_slot = item + 4 + 4 * int(action_dim) + 4 + 4  # + step, action, reward, discount
        return r * per_slot

    @property
    def nbytes(self) -> int:
        """Total bytes of all allocated arrays."""
        latents = 0 if self._latent is None else self._latent.nbytes
        return self.estimate_nbytes(
            self._capacity, self._item_shape, self._item_dtype, self._action_dim, self._k
        ) + latents

    @property
    def capacity(self) -> int:
        """Nominal number of transitions kept."""
        return self._capacity

    @property
    def frame_stack(self) -> int:
        """Items per observation."""
        return self._k

    @property
    def device(self) -> torch.device:
        """Device of sampled batches."""
        return self._device

    def _lo(self) -> int:
        """Absolute index of the oldest item present."""
        return max(self._first, self._n - self._r)

    @property
    def n(self) -> int:
        """Items ever written: the absolute index the next item gets."""
        return self._n

    @property
    def oldest(self) -> int:
        """Absolute index of the oldest item present."""
        return self._lo()

    @property
    def episode_start(self) -> int:
        """Absolute index of the current episode's first item (``n`` before any episode)."""
        return self._n - 1 - self._episode_step if self._episode_step >= 0 else self._n

    @property
    def episode_step(self) -> int:
        """Step in episode of the last item written (-1 before any episode)."""
        return self._episode_step

    @property
    def rng_state(self) -> dict[str, Any]:
        """The sampling Generator's bit-generator state (what ``state_dict`` saves as ``rng``)."""
        return self._rng.bit_generator.state

    @property
    def has_latents(self) -> bool:
        """Whether the buffer keeps a latent beside each item."""
        return self._latent is not None

    def __len__(self) -> int:
        """Number of valid (sampleable) transitions."""
        lo = self._lo()
        count = self._n - lo - self._starts
        # Only items among the first k present can miss a needed predecessor.
        head = np.arange(lo, min(lo + self._k, self._n))
        steps = self._step[head % self._r]
        count -= int(np.count_nonzero((steps >= 1) & (head - np.minimum(self._k, steps) < lo)))
        return count

    # ---- writing ----------------------------------------------------------

    def start_episode(self, item: np.ndarray, latent: np.ndarray | None = None) -> None:
        """Store the first item of an episode (the observation after reset).

        Args:
            item: Array of ``item_shape``.
            latent: The latent of the observation (buffers made with ``latent_dim``).
        """
        self._write(item, np.zeros(self._action_dim, np.float32), 0.0, 1.0, step=0, latent=latent)

    def add(
        self, action: np.ndarray, reward: float, discount: float, next_item: np.ndarray,
        latent: np.ndarray | None = None,
    ) -> None:
        """Store one transition of the current episode.

        Args:
            action: The action taken, shape ``(action_dim,)``.
            reward: Reward received.
            discount: Discount of the next state (1.0 unless terminal).
            next_item: Item observed after the action.
            latent: The latent of the observation ending at ``next_item`` (buffers made with
                ``latent_dim``).

        Raises:
            RuntimeError: If no episode was started.
        """
        if self._episode_step < 0:
            raise RuntimeError("call start_episode() before add()")
        self._write(next_item, action, reward, discount, step=self._episode_step + 1, latent=latent)

    def _write(
        self, item: np.ndarray, action: np.ndarray, reward: float, discount: float, *, step: int,
        latent: np.ndarray | None = None,
    ) -> None:
        item = np.asarray(item)
        if item.shape != self._item_shape:
            raise ValueError(f"item must have shape {self._item_shape}, got {item.shape}")
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (self._action_dim,):
            raise ValueError(f"action must have {self._action_dim} values, got {action.size}")
        if (self._latent is None) != (latent is None):
            raise ValueError("give a latent with every item exactly when the buffer has latent_dim")
        slot = self._n % self._r
        if self._latent is not None:
            self._latent[slot] = np.asarray(latent, dtype=np.float32).reshape(-1)
        if self._n - self._r >= self._lo() and self._step[slot] == 0:
            self._starts -= 1  # evicting an episode start
        self._items[slot] = item
        self._step[slot] = step
        self._action[slot] = action
        self._reward[slot] = reward
        self._discount[slot] = discount
        self._starts += int(step == 0)
        self._episode_step = step
        self._n += 1

    # ---- sampling ---------------------------------------------------------

    def _valid(self, a: np.ndarray) -> np.ndarray:
        steps = self._step[a % self._r]
        return (steps >= 1) & (a - np.minimum(self._k, steps) >= self._lo())

    def _draw(self, batch_size: int) -> np.ndarray:
        """Absolute indices of ``batch_size`` valid transitions, uniform, iid."""
        lo, n = self._lo(), self._n
        valid = len(self)
        if valid == 0:
            raise ValueError("cannot sample from a replay buffer with no transitions")
        # Oversample by the inverse acceptance rate so one round usually suffices.
        draws = min(int(np.ceil(batch_size * (n - lo) / valid * 1.1)) + 8, 1 << 20)
        chosen: list[np.ndarray] = []
        have = 0
        while have < batch_size:
            cand = self._rng.integers(lo, n, size=draws)
            cand = cand[self._valid(cand)]
            chosen.append(cand)
            have += cand.size
        return np.concatenate(chosen)[:batch_size]

    def sample(self, batch_size: int) -> Batch:
        """Sample transitions uniformly with replacement.

        Args:
            batch_size: Number of transitions, >= 1.

        Returns:
            A :class:`Batch` on the buffer's device.

        Raises:
            ValueError: If ``batch_size < 1`` or the buffer holds no transition.
        """
        _check_min("batch_size", batch_size, 1)
        a = self._draw(int(batch_size))
        if self._latent is not None:
            return self._latent_batch(a)
        k = self._k
        # Items a-k .. a, clamped to the episode start a - step[a]: obs = [:k], next = [1:].
        start = a - self._step[a % self._r]
        seq = np.maximum(a[:, None] + np.arange(-k, 1), start[:, None]) % self._r
        items = self._items[seq]  # (B, k+1, *item_shape)
        b = a.size
        flat = (b, k * self._item_shape[0], *self._item_shape[1:])
        slot = a % self._r
        return Batch(
            obs=self._to_torch(np.ascontiguousarray(items[:, :k]).reshape(flat)),
            action=self._to_torch(self._action[slot]),
            reward=self._to_torch(self._reward[slot][:, None]),
            discount=self._to_torch(self._discount[slot][:, None]),
            next_obs=self._to_torch(np.ascontiguousarray(items[:, 1:]).reshape(flat)),
        )

    def _latent_batch(self, a: np.ndarray) -> Batch:
        """Transitions ``a`` with the cached latents of obs (ending at a - 1) and next obs (at a)."""
        slot = a % self._r
        return Batch(
            obs=self._to_torch(self._latent[(a - 1) % self._r]),
            action=self._to_torch(self._action[slot]),
            reward=self._to_torch(self._reward[slot][:, None]),
            discount=self._to_torch(self._discount[slot][:, None]),
            next_obs=self._to_torch(self._latent[slot]),
            latent=True,
        )

    def _to_torch(self, array: np.ndarray) -> torch.Tensor:
        tensor = torch.from_numpy(array)
        if self._device.type == "cuda":
            return tensor.pin_memory().to(self._device, non_blocking=True)
        return tensor.to(self._device)

    # ---- checkpointing ----------------------------------------------------

    def _pieces(self) -> list[slice]:
        """The filled slots, oldest first, as at most two contiguous slices of the ring."""
        lo, n, r = self._lo(), self._n, self._r
        if n - lo == 0:
            return [slice(0, 0)]
        a, b = lo % r, n % r or r
        return [slice(a, b)] if a < b else [slice(a, r), slice(0, b)]

    def _arrays(self) -> dict[str, np.ndarray]:
        """The per-slot arrays a snapshot holds, by their key in ``state_dict``."""
        arrays = {"items": self._items, "step_in_episode": self._step, "action": self._action,
                  "reward": self._reward, "discount": self._discount}
        if self._latent is not None:
            arrays["latent"] = self._latent
        return arrays

    def layout(self) -> dict[str, Any]:
        """The fields a saved state must agree on (plus the capacity), as ``state_dict`` names them."""
        return {"capacity": self._capacity, "item_shape": list(self._item_shape),
                "item_dtype": self._item_dtype.str, "action_dim": self._action_dim, "frame_stack": self._k}

    def check_layout(self, state: dict[str, Any]) -> None:
        """Refuse a saved state of another item shape, dtype, action size or frame stack.

        Raises:
            ValueError: If the layouts are incompatible.
        """
        saved = (
            tuple(state["item_shape"]),
            np.dtype(state["item_dtype"]),
            int(state["action_dim"]),
            int(state["frame_stack"]),
        )
        mine = (self._item_shape, self._item_dtype, self._action_dim, self._k)
        if saved != mine:
            raise ValueError(f"incompatible replay state: saved {saved}, buffer {mine}")

    def arrays(self, start: int, stop: int, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Copies of the per-item arrays of absolute indices ``[start, stop)``, by their key in
        ``state_dict`` (those in ``names``, default all).

        Raises:
            ValueError: If the range is not among the items present.
        """
        if not self._lo() <= start <= stop <= self._n:
            raise ValueError(f"items [{start}, {stop}) are not all present (present: [{self._lo()}, {self._n}))")
        fields = self._arrays()
        names = list(fields if names is None else names)
        if start == stop:  # an empty view: an empty copy has zero strides, which torch cannot view as bytes
            return {name: fields[name][:0] for name in names}
        a, b = start % self._r, start % self._r + stop - start
        pieces = [slice(a, b)] if b <= self._r else [slice(a, self._r), slice(0, b - self._r)]
        return {name: np.concatenate([fields[name][p] for p in pieces]) for name in names}

    def load_ranges(self, n: int, oldest: int, episode_step: int, rng: dict[str, Any],
                    ranges: Iterable[tuple[int, dict[str, np.ndarray]]]) -> None:
        """Rebuild the ring from saved counters and ranges of items, as ``load_state_dict`` would.

        Args:
            n: Items ever written.
            oldest: Absolute index of the oldest item saved.
            episode_step: Step in episode of the last item.
            rng: The sampling Generator's bit-generator state.
            ranges: (first absolute index, arrays by their key in ``state_dict``), read one at a
                time; items before the oldest this ring keeps are skipped.
        """
        self._n = int(n)
        self._first = max(int(oldest), self._n - self._r, 0)
        fields = self._arrays()
        for first, arrays in ranges:
            for name, dest in fields.items():
                self._write_window(dest, [arrays[name]], int(first), self._first)
        self._episode_step = int(episode_step)
        self._starts = sum(int(np.count_nonzero(self._step[p] == 0)) for p in self._pieces())
        self._rng.bit_generator.state = rng

    def state_dict(self) -> dict[str, Any]:
        """The filled part of the buffer, oldest first, plus counters and RNG state.

        No copy of the frames is made: each per-step array is a list of (at most two) tensors
        that share memory with the ring's contiguous pieces, which ``torch.save`` writes out
        directly. So a snapshot costs no extra memory of the buffer's size.

        Returns:
            Lists of tensors, ints, strings and the numpy Generator's state dict; loadable
            with ``torch.load(..., weights_only=True)``.
        """
        pieces = self._pieces()
        return {
            **self.layout(),
            "n": self._n,
            "episode_step": self._episode_step,
            **{name: [torch.from_numpy(array[p]) for p in pieces] for name, array in self._arrays().items()},
            "rng": self._rng.bit_generator.state,
        }

    def _write_window(self, dest: np.ndarray, pieces: list[torch.Tensor | np.ndarray], first: int, lo: int) -> None:
        """Write saved items with absolute indices ``first, first + 1, ...`` into their slots,
        skipping those before ``lo`` (a smaller ring keeps the newest); piece by piece, so no
        concatenated copy is made."""
        a = first
        for piece in pieces:
            arr = piece.numpy() if isinstance(piece, torch.Tensor) else piece
            start, end = max(a, lo), a + len(arr)
            while start < end:  # split where the ring wraps
                slot = start % self._r
                stop = min(end, start + self._r - slot)
                dest[slot:slot + stop - start] = arr[start - a:stop - a]
                start = stop
            a = end

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict`.

        The saved item shape, dtype, action size and frame stack must match.
        The capacity may differ; a smaller ring keeps the newest items.

        Args:
            state: Output of :meth:`state_dict`.

        Raises:
            ValueError: If the layouts are incompatible.
        """
        self.check_layout(state)
        n = int(state["n"])
        fields = self._arrays()
        if ("latent" in fields) != ("latent" in state):
            raise ValueError("incompatible replay state: latents saved and expected differ")
        # each field: a list of pieces, oldest first (or one tensor, as 0.1 wrote it)
        parts = {k: v if isinstance(v, (list, tuple)) else [v] for k, v in ((k, state[k]) for k in fields)}
        count = sum(int(t.shape[0]) for t in parts["items"])
        lo = max(n - count, n - self._r, 0)
        for name, dest in fields.items():
            self._write_window(dest, parts[name], n - count, lo)
        self._n = n
        self._first = lo
        self._episode_step = int(state["episode_step"])
        self._starts = sum(int(np.count_nonzero(self._step[p] == 0)) for p in self._pieces())
        self._rng.bit_generator.state = state["rng"]
