"""Run folders: their names, their files, and their status. The one place that knows them.

A run folder (what ``cody train`` writes) holds ``config.json``, ``run_info.json``,
``train.csv``, ``eval.csv``, ``encoder.pt``, ``policy.pt``, ``snapshot.pt``, ``replay/`` (the
replay's episode files, which the snapshot lists), ``tb/`` (TensorBoard), ``videos/`` and, once
a tool has analysed it, ``analysis/`` (with the rollout cache in ``analysis/cache/``). Sweeps live under ``checkpoints/sweeps/``. train, transfer, sweep, report
and the analysis tools name, read and judge run folders through this module.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import io
import json
import os
import re
import shutil
import socket
import sys
import time
from collections.abc import Iterable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import RunLockedError, UsageError
from .fileio import JOURNAL_SUFFIX, atomic_write_text, discard_partial_writes, read_json_object, recover_files

ROOT = Path("checkpoints")
CONFIG, RUN_INFO, TRAIN_CSV, EVAL_CSV = "config.json", "run_info.json", "train.csv", "eval.csv"
ENCODER, POLICY, SNAPSHOT = "encoder.pt", "policy.pt", "snapshot.pt"
# the replay's completed episodes, one compressed file each (replay_files.EpisodeStore)
REPLAY = "replay"
# evaluation videos (videos/eval_<step>.mp4) and `cody video`'s default output
VIDEOS = "videos"
# TensorBoard events; what the analysis tools write (tsne, markov) and their rollout cache
TB, ANALYSIS, CACHE = "tb", "analysis", "cache"
SWEEPS = ROOT / "sweeps"
# what one seed of a transfer folder transferred (its source, mode and options): seed<N>/transfer.json
TRANSFER_INFO = "transfer.json"
TRAIN_COLUMNS = ["step", "episode", "episode_return", "wall_time", "steps_per_s"]
EVAL_COLUMNS = ["step", "return_mean", "return_std", "episodes", "wall_time"]
# held (flock) by the one process writing a run folder, which records its pid in it
WRITER_LOCK = ".writer.lock"
# the encoder a run started from (--encoder-init), found again wherever the folders move:
# its path relative to the run folder, the absolute path it had, and its digest
SOURCE_INFO = "source.json"
# what a run writes from its start to its first snapshot: a start that fails removes them
RUN_FILES = (CONFIG, RUN_INFO, SOURCE_INFO, TRAIN_CSV, EVAL_CSV, ENCODER, POLICY, SNAPSHOT, TB, VIDEOS)


# names ------------------------------------------------------------------------------------------
def run_name(task: str, method: str, seed: int) -> str:
    """``<task>-<method>-seed<N>``: the folder name of one training run."""
    return f"{task}-{method}-seed{seed}"


def parse_run_name(name: str, tasks: Iterable[str], methods: Iterable[str]) -> tuple[str, str] | None:
    """(task, method) of a folder named ``<task>-<method>`` or ``<task>-<method>-seed<N>``, else None."""
    name = re.sub(r"-seed\d+$", "", name)
    for task in sorted(tasks, key=len, reverse=True):
        if name.startswith(task + "-") and name[len(task) + 1:] in set(methods):
            return task, name[len(task) + 1:]
    return None


def run_dir(task: str, method: str, seed: int, root: str | os.PathLike = ROOT) -> Path:
    """``<root>/<task>-<method>-seed<N>``, where ``cody train`` writes by default."""
    return Path(root) / run_name(task, method, seed)


def shipped_dir(task: str, method: str) -> Path:
    """``checkpoints/<task>-<method>``: a run folder shipped with the repository."""
    return ROOT / f"{task}-{method}"


def shipped_encoders(task: str, methods: Iterable[str]) -> dict[str, Path]:
    """Method -> ``checkpoints/<task>-<method>/encoder.pt`` of every shipped encoder of ``task``."""
    return {m: shipped_dir(task, m) / ENCODER for m in methods if (shipped_dir(task, m) / ENCODER).is_file()}


def transfer_dir(src: str, dst: str, method: str, seed: int) -> Path:
    """``checkpoints/transfer-<src>-to-<dst>-<method>-seed<N>``, where ``cody transfer`` writes."""
    return ROOT / f"transfer-{src}-to-{dst}-{method}-seed{seed}"


def transfer_arm(folder: Path, seed: int, arm: str) -> Path:
    """``<transfer folder>/seed<N>/<arm>``: the run folder of one arm ("transfer" or "baseline")."""
    return Path(folder) / f"seed{seed}" / arm


def transfer_arm_of(path: Path) -> str | None:
    """"transfer" or "baseline" when ``path`` is an arm of a transfer folder, else None."""
    path = Path(path)
    if path.name in ("transfer", "baseline") and path.parent.name.startswith("seed"):
        return path.name
    return None


def arm_folders(folder: Path, arm: str) -> dict[int, Path]:
    """Seed -> run folder of every ``seed<N>/<arm>`` under a transfer folder."""
    return {int(p.parent.name[4:]): p for p in sorted(Path(folder).glob(f"seed*/{arm}"))
            if p.parent.name[4:].isdigit() and p.is_dir()}


def encoder_file(path: str | os.PathLike) -> Path:
    """The ``encoder.pt`` of a run folder, or ``path`` itself when it is a file."""
    path = Path(path)
    return path / ENCODER if path.is_dir() else path


def policy_file(path: str | os.PathLike) -> Path:
    """The ``policy.pt`` of a run folder, or ``path`` itself when it is a file."""
    path = Path(path)
    return path / POLICY if path.is_dir() else path


def resolve_checkpoint(path: str | os.PathLike) -> tuple[Path, Path | None]:
    """The checkpoint that describes the task, and the policy.pt that can act on it (or None).

    ``path`` is a policy.pt (both), an encoder.pt (itself, and the policy.pt beside it when
    there is one) or a run folder (its policy.pt, else its encoder.pt). A file is judged by the
    format it records, not by its name (torch is imported to read it; a folder needs none).

    Raises:
        UsageError: a folder without either file, or a snapshot.pt.
        CheckpointError: a file that is not a cody checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        if (path / POLICY).is_file():
            return path / POLICY, path / POLICY
        if (path / ENCODER).is_file():
            return path / ENCODER, None
        raise UsageError(f"{path}: not a run folder (it holds neither {POLICY} nor {ENCODER})")
    from .checkpoints import ENCODER_FORMAT, POLICY_FORMAT, checkpoint_format

    kind = checkpoint_format(path)
    if kind == POLICY_FORMAT:
        return path, path
    if kind == ENCODER_FORMAT:
        beside = path.parent / POLICY
        return path, beside if beside.is_file() else None
    raise UsageError(f"{path}: is a '{kind}' file; pass a {POLICY}, an {ENCODER} or a run folder")


def analysis_dir(checkpoint: str | os.PathLike) -> Path:
    """``<run folder>/analysis``: where the analysis tools write by default, for a checkpoint
    file (encoder.pt, or an external encoder's file) or a run folder."""
    return encoder_file(checkpoint).parent / ANALYSIS


def rollout_cache_dir(checkpoint: str | os.PathLike) -> Path:
    """``<run folder>/analysis/cache``: cached rollouts of a checkpoint."""
    return analysis_dir(checkpoint) / CACHE


def tb_dir(folder: str | os.PathLike) -> Path:
    """``<run folder>/tb``: the run's TensorBoard events."""
    return Path(folder) / TB


def sweep_dir(name: str) -> Path:
    """``checkpoints/sweeps/<name>``: a sweep's default folder."""
    return SWEEPS / name


def eval_video(folder: str | os.PathLike, step: int) -> Path:
    """``<run folder>/videos/eval_<step>.mp4``: the video of the evaluation at env step ``step``."""
    return Path(folder) / VIDEOS / f"eval_{step}.mp4"


def trained_or_shipped_encoder(task: str, method: str, seed: int) -> Path:
    """``checkpoints/<task>-<method>-seed<N>/encoder.pt`` when it exists, else the shipped
    ``checkpoints/<task>-<method>/encoder.pt`` when that exists, else the first (to name it)."""
    trained = run_dir(task, method, seed) / ENCODER
    shipped = shipped_dir(task, method) / ENCODER
    return shipped if not trained.is_file() and shipped.is_file() else trained


def source_info(folder: str | os.PathLike) -> dict[str, Any]:
    """A run folder's ``source.json`` (path relative to the folder, absolute path, digest of the
    encoder it started from), or {} for a folder without one (no source, or an older version).

    Raises:
        UsageError: a source.json that is not a JSON object.
    """
    return read_json(Path(folder), SOURCE_INFO) if (Path(folder) / SOURCE_INFO).is_file() else {}


def source_candidates(folder: str | os.PathLike, recorded: str | os.PathLike) -> list[Path]:
    """Where the source encoder of the run in ``folder`` may be, in order: by source.json's path
    relative to the folder (it moves with it), by ``recorded`` (the path config.json or policy.pt
    holds: absolute in folders of older versions), by source.json's absolute path."""
    info = source_info(folder)
    paths = [Path(folder) / info["path"]] if isinstance(info.get("path"), str) else []
    paths.append(Path(recorded))
    if isinstance(info.get("absolute"), str):
        paths.append(Path(info["absolute"]))
    return list(dict.fromkeys(paths))


# the writer's lock --------------------------------------------------------------------------------
def _holder(fd: int) -> dict[str, Any]:
    """What the lock file at ``fd`` says of its holder ({} while a new holder has not written it)."""
    for _ in range(20):  # a holder writes its pid just after taking the lock
        text = os.pread(fd, 4096, 0).decode(errors="replace")
        try:
            return json.loads(text)
        except ValueError:
            time.sleep(0.01)
    return {}


def _who(holder: dict[str, Any]) -> str:
    host = f" on {holder['host']}" if holder.get("host") not in (None, socket.gethostname()) else ""
    since = f", since {holder['since']}" if holder.get("since") else ""
    return f"pid {holder.get('pid', '?')}{host}{since}"


def _take(path: Path) -> int:
    """Open and flock ``path``; its descriptor, the lock held and the file still at ``path``.

    Raises:
        RunLockedError: a live process holds the lock.
    """
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise
            holder = _holder(fd)
            os.close(fd)
            raise RunLockedError(f"run folder {path.parent} is being written by another process ({_who(holder)}); "
                                 "wait for it to end, or stop it, then try again") from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:  # else its holder removed it between our open and our lock: open the new one
            return fd
        os.close(fd)


@contextmanager
def writer_lock(folder: str | os.PathLike) -> Iterator[bool]:
    """Hold ``<folder>/.writer.lock`` while writing the run folder; yields whether it existed.

    The lock is ``flock``'s: taken atomically by the kernel and released by it when the holder
    exits, however it ends (kill -9 included), so a lock left behind is never mistaken for a
    live one and pid reuse cannot fool it. The file records the holder's pid, host and start,
    to name it. A file whose lock is free was left by a process that died: it is taken over with
    a note. On leaving, the file is removed, and so is the folder when this created it and it
    stayed empty (a refused run leaves nothing).

    Raises:
        RunLockedError: a live process writes the folder.
    """
    folder = Path(folder)
    existed = folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / WRITER_LOCK
    try:
        fd = _take(path)
    except RunLockedError:
        raise
    except BaseException:
        _remove_if_empty(folder, existed)
        raise
    try:
        left = _holder(fd) if os.fstat(fd).st_size else {}
        if left:
            print(f"note: run folder {folder}: took over the lock left by {_who(left)}, which no longer holds it "
                  "(it was killed or crashed)", file=sys.stderr)
        me = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%d %H:%M:%S %Z")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(me).encode(), 0)
        yield existed
    finally:
        Path(path).unlink(missing_ok=True)  # before the unlock: a waiter then finds the file gone
        os.close(fd)
        _remove_if_empty(folder, existed)


def _remove_if_empty(folder: Path, existed: bool) -> None:
    if not existed and folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()


def _occupied(folder: Path) -> bool:
    """Whether ``folder`` holds anything but its writer's lock."""
    return folder.is_dir() and any(p.name != WRITER_LOCK for p in folder.iterdir())


# the folder's life -------------------------------------------------------------------------------
def check_flags(resume: bool, force: bool) -> None:
    """Refuse ``--resume`` with ``--force``."""
    if resume and force:
        raise UsageError("--resume and --force exclude each other")


def check_resumable(folder: Path) -> None:
    """Refuse a resume of ``folder`` that has no snapshot, reading only: no file is completed
    or removed, so it is safe while another process writes the folder (``prepare``, under the
    writer's lock, completes an interrupted write first).

    Raises:
        UsageError: neither a snapshot nor a stopped write that may complete one.
    """
    if (folder / SNAPSHOT).is_file() or any(folder.glob(f".*{JOURNAL_SUFFIX}")):
        return
    raise UsageError(f"cannot resume: {folder / SNAPSHOT} does not exist")


def prepare(folder: Path, resume: bool, force: bool) -> None:
    """Apply the run-folder rules: never overwrite without ``force``; resuming needs a snapshot.

    Call it while holding the folder's ``writer_lock``: with ``resume`` it completes or removes
    the files of an interrupted write, which would break a live writer's.

    Raises:
        UsageError: both flags, resume without a snapshot, or an existing folder without force.
    """
    check_flags(resume, force)
    if resume:
        if folder.is_dir():  # a checkpoint write stopped between its renames is completed first
            for note in recover_files(folder):
                print(f"note: {note}", file=sys.stderr)
        check_resumable(folder)  # no journal is left: the snapshot itself is needed
        return
    if _occupied(folder):
        if not force:
            raise UsageError(f"run folder {folder} already exists; pass --resume to continue it "
                             "or --force to replace it")
        _empty(folder)
    folder.mkdir(parents=True, exist_ok=True)


def _remove(entry: Path) -> None:
    shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()


def _empty(folder: Path) -> None:
    """Remove everything in ``folder`` but the lock this process holds."""
    for entry in folder.iterdir():
        if entry.name != WRITER_LOCK:
            _remove(entry)


def discard_failed_start(folder: Path) -> None:
    """Remove what a run that stopped before its first snapshot wrote (``RUN_FILES`` and its
    temporaries), so that the same command can start it again; other files (a sweep's log) stay."""
    for name in RUN_FILES:
        if (folder / name).exists() or (folder / name).is_symlink():
            _remove(folder / name)
    discard_partial_writes(folder)  # the temporaries of a write it was in


def prepare_seed_folder(folder: Path, resume: bool, force: bool, existed: bool | None = None) -> None:
    """The rules for a transfer seed's folder (``seed<N>/``, holding one run folder per arm):
    an existing one needs ``resume`` or ``force`` (each arm then applies ``prepare``'s rules).

    ``existed``: whether the folder existed before this process's ``writer_lock`` made it
    (default: whether it exists now).

    With ``force`` an existing folder is emptied first (its arms, its transfer.json: whatever an
    earlier call left, so no stale arm is plotted or reported); an arm that another live process
    writes refuses it before anything is removed.

    Raises:
        UsageError: both flags, or an existing folder without either (RunLockedError: an arm
            being written).
    """
    check_flags(resume, force)
    if (folder.exists() if existed is None else existed) and not (resume or force):
        raise UsageError(f"run folder {folder} already exists; pass --resume to continue it or --force to replace it")
    if force and folder.is_dir():
        arms = [p for p in folder.iterdir() if p.is_dir() and not p.is_symlink()]
        with ExitStack() as held:
            for arm in arms:  # every arm's writer lock first: refused before anything goes
                held.enter_context(writer_lock(arm))
            for arm in arms:
                _empty(arm)
        for entry in folder.iterdir():
            if entry.name != WRITER_LOCK:
                _remove(entry)
    folder.mkdir(parents=True, exist_ok=True)


@dataclass(frozen=True)
class RunStatus:
    """``state`` is new (nothing to resume), partial (a snapshot to resume), done (an encoder
    and an evaluation at or past the budget) or kept (results short of the budget and no
    snapshot to continue them from: only a new run, which deletes them, can go further);
    ``step`` and ``last_eval`` from eval.csv."""

    state: str
    step: int
    last_eval: float | None


def status(folder: Path, steps: int) -> RunStatus:
    """Where a run folder stands against a budget of ``steps`` environment steps."""
    rows = read_eval(folder) if (folder / EVAL_CSV).is_file() else []
    step, last = (rows[-1]["step"], rows[-1]["return_mean"]) if rows else (0, None)
    if (folder / ENCODER).is_file() and step >= steps:
        return RunStatus("done", step, last)
    if (folder / SNAPSHOT).is_file():
        return RunStatus("partial", step, last)
    if has_results(folder):
        return RunStatus("kept", step, last)
    return RunStatus("new", 0, None)


def has_results(folder: Path) -> bool:
    """Whether a run folder holds results: an encoder.pt, a policy.pt, or an evaluation in eval.csv."""
    folder = Path(folder)
    return (folder / ENCODER).is_file() or (folder / POLICY).is_file() or bool(read_csv(folder / EVAL_CSV))


# files -------------------------------------------------------------------------------------------
def write_json(folder: Path, name: str, data: dict[str, Any]) -> None:
    """Write ``config.json`` or ``run_info.json`` atomically, keys sorted for diffs."""
    atomic_write_text(folder / name, json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")


def read_json(folder: Path, name: str = CONFIG) -> dict[str, Any]:
    """A run folder's ``config.json`` (or another JSON file of it).

    Raises:
        UsageError: the file does not exist, or is empty, not valid JSON or not a JSON object
            (one line naming it and what is wrong).
    """
    path = Path(folder) / name
    if not path.is_file():
        raise UsageError(f"{path} does not exist")
    return read_json_object(path, UsageError)


def read_csv(path: Path) -> list[dict[str, str]]:
    """Rows of a CSV log as dicts by column name ([] for a missing file)."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def read_eval(folder: Path) -> list[dict[str, float]]:
    """eval.csv as ``{"step": int, "return_mean": float, "return_std": float}`` rows."""
    return [{"step": int(float(r["step"])), "return_mean": float(r["return_mean"]),
             "return_std": float(r["return_std"])} for r in read_csv(Path(folder) / EVAL_CSV)]


def seconds_per_1k(folder: Path) -> float | None:
    """Wall seconds per 1000 environment steps, from train.csv's last row (None without one)."""
    rows = read_csv(Path(folder) / TRAIN_CSV)
    if not rows or float(rows[-1]["step"]) <= 0:
        return None
    return float(rows[-1]["wall_time"]) / float(rows[-1]["step"]) * 1000.0


class CsvLog:
    """Append-only CSV with a fixed header, flushed per row."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path, self.columns = path, columns
        new = not path.exists() or path.stat().st_size == 0
        self._file = path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=columns, extrasaction="ignore")
        if new:
            self._writer.writeheader()
            self._file.flush()

    def write(self, row: dict) -> None:
        self._writer.writerow({k: row.get(k, "") for k in self.columns})
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def truncate_csv(path: Path, max_step: int) -> None:
    """Drop rows whose ``step`` exceeds ``max_step`` (logged after the snapshot a run resumes from)."""
    if not path.exists():
        return
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        header, rows = reader.fieldnames, list(reader)
    if not header:
        return
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=header, lineterminator="\r\n")
    writer.writeheader()
    writer.writerows(r for r in rows if int(float(r["step"])) <= max_step)
    atomic_write_text(path, buf.getvalue())
