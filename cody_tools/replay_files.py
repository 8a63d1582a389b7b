"""Replay frames written once: each completed episode to its own compressed file in the run folder.

A snapshot then holds no frames but those of the episode in progress. ``EpisodeStore.state``
lists the files the ring needs (name, first absolute index, item count, SHA-256 of the file's
bytes) and ``EpisodeStore.restore`` rebuilds the ring from them, refusing a missing or damaged
file in one line that names it. A file is written atomically (temporary file, fsync, rename) and
never rewritten; one that the snapshot does not list (written after it by a run killed later) is
never read, and is deleted or replaced when the run writes that episode again.

Each file is an ``.npz`` (``np.savez_compressed``, read with ``allow_pickle=False``) of one
episode's ``items``, ``step_in_episode``, ``action``, ``reward``, ``discount`` (and ``latent``
in a buffer that keeps latents), plus ``first``, its first absolute index.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .errors import CheckpointError
from .fileio import atomic_write_files, bytes_digest
from .replay import ReplayBuffer

__all__ = ["EpisodeFile", "EpisodeStore", "is_episode_state", "STATE_FORMAT"]

STATE_FORMAT = "episode-files"
STATE_VERSION = 1
PATTERN = "episode_*.npz"
# what a write killed half-way leaves (fileio's temporary files)
TEMP_PATTERN = ".episode_*.tmp"


def is_episode_state(state: dict[str, Any]) -> bool:
    """Whether a snapshot's replay part is an ``EpisodeStore.state`` (not a whole ``state_dict``)."""
    return isinstance(state, dict) and state.get("format") == STATE_FORMAT


def file_name(first: int) -> str:
    """The name of the episode file whose first item has absolute index ``first``."""
    return f"episode_{first:012d}.npz"


@dataclass(frozen=True)
class EpisodeFile:
    """One written episode: its file's name, first absolute index, item count and SHA-256."""

    name: str
    first: int
    count: int
    digest: str

    @property
    def end(self) -> int:
        """One past its last absolute index."""
        return self.first + self.count


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]


def _npz_bytes(first: int, arrays: dict[str, np.ndarray]) -> bytes:
    out = io.BytesIO()
    np.savez_compressed(out, first=np.int64(first), **arrays)
    return out.getvalue()


class EpisodeStore:
    """The episode files of one replay, in ``folder`` (``<run_dir>/replay``); holds no frames.

    Typical use::

        store.flush(replay)                 # after each start_episode, and before a snapshot
        snap["replay"] = store.state(replay)
        ...                                 # write the snapshot
        store.prune(snap["replay"])
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self._files: list[EpisodeFile] = []  # oldest first
        self._next = 0  # absolute index of the first item in no file

    @property
    def files(self) -> list[EpisodeFile]:
        """The files written or restored, oldest first."""
        return list(self._files)

    # ---- writing ----------------------------------------------------------

    def flush(self, replay: ReplayBuffer) -> None:
        """Write each completed episode of ``replay`` that is in no file yet, one file each.

        Raises:
            WriteFailedError: the OS refused a write (a full disk); no partial file is left.
        """
        start, end = max(self._next, replay.oldest), replay.episode_start
        if start >= end:
            return
        steps = replay.arrays(start, end, ["step_in_episode"])["step_in_episode"]
        cuts = [start, *(start + np.flatnonzero(steps[1:] == 0) + 1).tolist(), end]
        for a, b in zip(cuts[:-1], cuts[1:]):
            self._write(a, replay.arrays(a, b))
        self._next = end

    def _write(self, first: int, arrays: dict[str, np.ndarray]) -> None:
        data = _npz_bytes(first, arrays)
        name = file_name(first)
        atomic_write_files([(self.folder / name, lambda stream: stream.write(data), len(data))])
        self._files.append(EpisodeFile(name, first, len(arrays["items"]), bytes_digest(data)))

    # ---- the snapshot's part ----------------------------------------------

    def state(self, replay: ReplayBuffer) -> dict[str, Any]:
        """What a snapshot stores in place of ``replay.state_dict()``: layout, counters, the
        sampling RNG, the files the ring needs, and the arrays of the episode in progress.

        Returns:
            Tensors, ints, strings, lists and dicts: loadable with ``torch.load(..., weights_only=True)``.

        Raises:
            ValueError: completed episodes are in no file yet (call ``flush`` first).
        """
        lo, current = replay.oldest, max(replay.episode_start, replay.oldest)
        if max(self._next, lo) < current:
            raise ValueError(f"replay items [{max(self._next, lo)}, {current}) are in no file: flush the store first")
        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            **replay.layout(),
            "latents": replay.has_latents,
            "n": replay.n,
            "oldest": lo,
            "episode_step": replay.episode_step,
            "rng": replay.rng_state,
            "files": [asdict(f) for f in self._files if f.end > lo],
            "current_first": current,
            "current": {k: torch.from_numpy(v) for k, v in replay.arrays(current, replay.n).items()},
        }

    def prune(self, state: dict[str, Any]) -> None:
        """Delete the episode files ``state`` (that of the snapshot just written) does not need:
        those wholly evicted from the ring, and any this store did not write (a killed run's).
        Files written after ``state`` was taken are kept."""
        lo = int(state["oldest"])
        self._files = [f for f in self._files if f.end > lo]
        keep = {f["name"] for f in state["files"]} | {f.name for f in self._files}
        for path in [*self.folder.glob(PATTERN), *self.folder.glob(TEMP_PATTERN)]:
            if path.name not in keep:
                path.unlink(missing_ok=True)

    # ---- reading ----------------------------------------------------------

    def restore(self, replay: ReplayBuffer, state: dict[str, Any]) -> None:
        """Rebuild ``replay`` from a ``state``, as ``replay.load_state_dict`` rebuilds it from a
        whole ``state_dict``: the same items in the same slots, counters and sampling RNG.

        Every listed file is read and its digest checked. Files the state does not list are
        deleted. A file that fails its checks may leave ``replay`` partly rebuilt.

        Raises:
            CheckpointError: a listed file is missing, damaged or unreadable (one line naming it).
            ValueError: the state does not fit ``replay`` (another layout), or is inconsistent.
        """
        replay.check_layout(state)
        if bool(state["latents"]) != replay.has_latents:
            raise ValueError("incompatible replay state: latents saved and expected differ")
        files = [EpisodeFile(str(f["name"]), int(f["first"]), int(f["count"]), str(f["digest"]))
                 for f in state["files"]]
        current = int(state["current_first"])
        self._check_cover(files, int(state["oldest"]), current)
        for f in files:
            if not (self.folder / f.name).is_file():
                raise self._missing(f)
        replay.load_ranges(int(state["n"]), int(state["oldest"]), int(state["episode_step"]), state["rng"],
                           self._ranges(files, replay, current, state["current"]))
        self._files, self._next = files, current
        self.prune(state)

    @staticmethod
    def _check_cover(files: list[EpisodeFile], oldest: int, current: int) -> None:
        """The files, then the episode in progress, cover every saved index once, in order."""
        start = at = files[0].first if files else current
        for f in files:
            if f.first != at:
                raise ValueError(f"replay files do not follow on: {f.name} starts at {f.first}, expected {at}")
            at = f.end
        if at != current or start > oldest:
            raise ValueError(f"replay files cover [{start}, {at}), expected [{oldest}, {current})")

    def _ranges(self, files: list[EpisodeFile], replay: ReplayBuffer, current: int,
                arrays: dict[str, torch.Tensor]) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        for f in files:
            yield f.first, self._read(f, replay)
        yield current, {k: v.numpy() for k, v in arrays.items()}

    def _missing(self, f: EpisodeFile) -> CheckpointError:
        return CheckpointError(f"{self.folder / f.name}: missing: the snapshot needs its {f.count} replay items "
                               f"(from index {f.first})")

    def _read(self, f: EpisodeFile, replay: ReplayBuffer) -> dict[str, np.ndarray]:
        """The arrays of a listed file, its bytes checked against the recorded digest."""
        path = self.folder / f.name
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise self._missing(f) from None
        except OSError as exc:
            raise CheckpointError(f"{path}: cannot be read ({exc.strerror or exc})") from None
        if bytes_digest(raw) != f.digest:
            raise CheckpointError(f"{path}: damaged: its SHA-256 differs from the one the snapshot recorded "
                                  f"({f.digest[:16]}...)")
        try:
            with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise CheckpointError(f"{path}: unreadable ({_first_line(exc)})") from None
        names = set(replay.arrays(replay.n, replay.n))  # the buffer's array names (an empty range)
        lengths = {len(arrays[k]) for k in names if k in arrays}
        if set(arrays) != names | {"first"} or int(arrays["first"]) != f.first or lengths != {f.count}:
            raise CheckpointError(f"{path}: does not hold the {f.count} replay items from index {f.first} "
                                  "the snapshot lists")
        return arrays
