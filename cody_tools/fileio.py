"""The one place that writes files atomically (a temporary file in the same folder, synced, then
renamed and the folder synced), writes groups of files all or nothing (a journal names the
group's synced temporaries before any is renamed, so a kill between renames is completed by
``recover_files``), hashes files, and reads JSON files with one-line errors."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Callable

from .errors import WriteFailedError

# the name of every temporary file: .<name>.<random>.tmp beside the file it becomes
TMP_SUFFIX = ".tmp"
# a group's journal, beside its first file: .<first name>.group.json
JOURNAL_SUFFIX = ".group.json"


def fsync_file(path: str | os.PathLike) -> None:
    """Flush a file's data to its disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(folder: str | os.PathLike) -> None:
    """Flush a folder's entries (the renames and removals in it) to its disk."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)``, sync the temporary file, rename it over ``path``, sync the folder.

    A failed write leaves any previous file at ``path`` untouched and no temporary file behind;
    once this returns, the new file survives a crash of the machine.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600 files
        fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write a text file atomically."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write a binary file atomically."""
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, hex, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def bytes_digest(data: bytes) -> str:
    """SHA-256 of ``data``, hex: ``file_digest`` of a file holding those bytes."""
    return hashlib.sha256(data).hexdigest()


# reading JSON files --------------------------------------------------------------------------------
def parse_json_object(path: str | os.PathLike, raw: bytes, error: type[Exception]) -> dict[str, Any]:
    """The JSON object in ``raw`` (the bytes of ``path``).

    Raises:
        error: one line naming ``path`` and what is wrong: empty, not UTF-8 text, not valid JSON
            (where the parser stopped), or JSON that is not an object of fields.
    """
    if not raw.strip():
        raise error(f"{path}: is empty ({len(raw)} bytes), expected a JSON object (a write that did not finish?)")
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise error(f"{path}: is not UTF-8 text (byte {exc.start}), expected a JSON object") from None
    except json.JSONDecodeError as exc:
        raise error(f"{path}: is not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    if not isinstance(data, dict):
        raise error(f"{path}: holds a JSON {type(data).__name__}, expected an object of fields")
    return data


def read_json_object(path: str | os.PathLike, error: type[Exception]) -> dict[str, Any]:
    """The JSON object in the file ``path`` (see ``parse_json_object``).

    Raises:
        error: the file cannot be read, or see ``parse_json_object``.
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot be read ({exc.strerror or exc})") from None
    return parse_json_object(path, raw, error)


# writing a group of files all or nothing ------------------------------------------------------------
class Stream:
    """A write-only binary stream over a file descriptor that keeps the OSError of a failed write.

    ``torch.save`` turns an exception raised by ``write`` into a RuntimeError without its errno;
    the stream keeps it so the caller can say what failed (a full disk, a file-size limit).
    """

    def __init__(self, fd: int) -> None:
        self.fd, self.written, self.error = fd, 0, None

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        done = 0
        try:
            while done < len(view):
                done += os.write(self.fd, view[done:])
        except OSError as exc:
            self.error = exc
            raise
        finally:
            self.written += done
        return done

    def flush(self) -> None:
        pass

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return os.lseek(self.fd, offset, whence)

    def tell(self) -> int:
        return os.lseek(self.fd, 0, os.SEEK_CUR)


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def _failure(path: Path, stream: Stream, needed: int, kept: list[str]) -> WriteFailedError:
    exc = stream.error
    assert exc is not None
    free = shutil.disk_usage(path.parent).free
    return WriteFailedError(
        f"could not write {path}: {exc.strerror or exc} after {_mb(stream.written)} of the about "
        f"{_mb(needed)} it needs ({_mb(free)} free on its file system); the run stopped, the partial file "
        f"was removed and the previous {', '.join(kept)} kept: make room, then continue with --resume")


def _journal_path(first: Path) -> Path:
    return first.parent / f".{first.name}{JOURNAL_SUFFIX}"


def _write_temps(files: Sequence[tuple[Path, Callable[[Stream], None], int]], tmps: list[str]) -> None:
    """Write each file to a synced temporary beside it (appended to ``tmps`` as it is made)."""
    for path, write, needed in files:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
        tmps.append(tmp)
        stream = Stream(fd)
        try:
            write(stream)
            os.fsync(fd)  # the data is on disk before the rename makes it the file
        except Exception:
            if stream.error is not None:
                raise _failure(path, stream, needed, [p.name for p, _, _ in files]) from None
            raise
        finally:
            os.close(fd)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600 files


def atomic_write_files(files: Sequence[tuple[Path, Callable[[Stream], None], int]]) -> None:
    """Write several files all or nothing: each to a synced temporary beside it, then rename them all.

    Before the first rename, a journal (``.<first name>.group.json`` beside the first file) names
    every temporary and the file it becomes; it is removed after the last. A process killed
    between renames leaves the journal and the temporaries not yet renamed, and
    ``recover_files`` completes the group: the files are then all new or all previous.

    Args:
        files: (path, write, needed): ``write(stream)`` writes the file's bytes to ``stream``;
            ``needed`` is about how many bytes it takes, for the message of a failed write.

    Raises:
        WriteFailedError: a write the OS refused (a full disk, a file-size limit, an I/O error):
            every temporary is removed and every previous file at the paths is kept.
    """
    tmps: list[str] = []
    journal = _journal_path(files[0][0]) if len(files) > 1 else None
    committed = False
    try:
        _write_temps(files, tmps)
        if journal is not None:
            names = [[os.path.relpath(t, journal.parent), os.path.relpath(p, journal.parent)]
                     for t, (p, _, _) in zip(tmps, files)]
            atomic_write_text(journal, json.dumps({"renames": names}) + "\n")
            committed = True  # from here on the group is the new one: a failed rename is completed later
        for tmp, (path, _, _) in zip(tmps, files):
            os.replace(tmp, path)
        for folder in {p.parent for p, _, _ in files}:
            fsync_dir(folder)
        if journal is not None:
            journal.unlink()
            fsync_dir(journal.parent)
    finally:
        if not committed:
            for tmp in tmps:
                Path(tmp).unlink(missing_ok=True)


def recover_files(folder: str | os.PathLike) -> list[str]:
    """Complete the groups of files a killed ``atomic_write_files`` left half renamed in ``folder``,
    and remove the temporaries of writes that never finished.

    Each journal's temporaries were synced before it was written, so the renames it names that
    are left are done: the group is then wholly the new one. A temporary no journal names
    belonged to a write that had not finished, and goes.

    Returns:
        one line per group completed, naming its files.
    """
    folder = Path(folder)
    done, named = [], set()
    for journal in sorted(folder.glob(f".*{JOURNAL_SUFFIX}")):
        try:
            renames = json.loads(journal.read_text())["renames"]
        except (OSError, ValueError, KeyError, TypeError):
            renames = None  # a journal not wholly written: its group had not started renaming
        for tmp, path in renames or []:
            if (folder / tmp).is_file():
                os.replace(folder / tmp, folder / path)
            named.add((folder / tmp).resolve())
        if renames:
            fsync_dir(folder)
            done.append(f"{folder}: completed the write of {', '.join(p for _, p in renames)} that was "
                        "stopped between its renames")
        journal.unlink()
    for tmp in folder.glob(f".*{TMP_SUFFIX}"):
        if tmp.resolve() not in named and tmp.is_file():
            tmp.unlink()
    fsync_dir(folder)
    return done


def discard_partial_writes(folder: str | os.PathLike) -> None:
    """Remove the journals and temporaries of unfinished writes in ``folder``, completing none."""
    for path in [*Path(folder).glob(f".*{JOURNAL_SUFFIX}"), *Path(folder).glob(f".*{TMP_SUFFIX}")]:
        path.unlink(missing_ok=True)
