"""Damaged checkpoints and snapshots are refused in one line; old files without a digest still load,
with a one-line warning.

Every file is a real one written by a tiny training run (``smoke_run``), copied, then damaged
the way disks and copies damage files: cut short, a byte flipped, rewritten with a tensor of
another shape, or written by a newer format.
"""

from __future__ import annotations

import hashlib
import shutil
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from cody_tools import CheckpointError, load_encoder, load_policy, train
from cody_tools.checkpoints import (DIGEST_KEY, FORMAT_VERSION, load_snapshot, payload_digest,
                                    read_checkpoint)
from cody_tools.encoders import describe_cody_file
from cody_tools.errors import CheckpointWarning
from helpers import save_edited, tiny_config

pytestmark = pytest.mark.usefixtures("one_thread")
LOADERS = {"encoder.pt": load_encoder, "policy.pt": load_policy, "snapshot.pt": load_snapshot}


def refused(path: Path, *needles: str) -> str:
    """The file's loader refuses it with one line that names the file and holds every needle."""
    with pytest.raises(CheckpointError) as err:
        LOADERS[path.name](path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)
    return msg


def copy_of(run: Path, name: str, tmp_path: Path) -> Path:
    folder = tmp_path / "copy"
    folder.mkdir(exist_ok=True)
    return Path(shutil.copy(run / name, folder / name))


def raw(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def same_payload(a: dict, b: dict) -> bool:
    """Both payloads bit for bit (their digests cover every tensor byte and every value)."""
    return payload_digest(a) == payload_digest(b)


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_every_file_records_the_digest_of_its_payload(smoke_run, name):
    data = raw(smoke_run / name)
    assert data[DIGEST_KEY].startswith("sha256-crc32:") and data[DIGEST_KEY] == payload_digest(data)
    LOADERS[name](smoke_run / name)


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_a_truncated_file_is_refused_at_every_cut(smoke_run, tmp_path, name):
    whole = (smoke_run / name).read_bytes()
    path = copy_of(smoke_run, name, tmp_path)
    for cut in (1, 64, len(whole) // 3, len(whole) // 2, len(whole) - 100, len(whole) - 22, len(whole) - 1):
        path.write_bytes(whole[:cut])
        msg = refused(path, "damaged")
        if cut >= 64:
            assert f"truncated ({cut} bytes" in msg


def _tensor_offsets(path: Path) -> list[int]:
    """File offsets of the first byte of each tensor record's data."""
    with zipfile.ZipFile(path) as z, path.open("rb") as f:
        out = []
        for info in z.infolist():
            if "/data/" in info.filename and info.file_size:
                f.seek(info.header_offset + 26)
                name_len, extra_len = np.frombuffer(f.read(4), dtype="<u2")
                out.append(info.header_offset + 30 + int(name_len) + int(extra_len))
        return out


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_a_flipped_byte_in_a_tensor_the_metadata_or_the_archive_is_refused(smoke_run, tmp_path, name):
    whole = (smoke_run / name).read_bytes()
    path = copy_of(smoke_run, name, tmp_path)
    offsets = _tensor_offsets(smoke_run / name)
    with zipfile.ZipFile(smoke_run / name) as z:
        pkl = next(i for i in z.infolist() if i.filename.endswith("data.pkl"))
        task_at = whole.index(b"cartpole-swingup", pkl.header_offset)
    digest_words = "does not match the digest recorded"
    cases = {"first tensor": (offsets[0], digest_words), "last tensor": (offsets[-1] + 3, digest_words),
             "a value in the metadata": (task_at + 3, digest_words),
             "the archive's directory": (len(whole) - 30, "damaged")}
    for what, (at, words) in cases.items():
        damaged = bytearray(whole)
        damaged[at] ^= 0x10
        path.write_bytes(bytes(damaged))
        refused(path, words)


def test_no_flipped_byte_loads_as_other_weights(smoke_run, tmp_path):
    """Flip 150 bytes spread over encoder.pt, one at a time: each is refused, or the payload
    read is the one written (a flip in the archive's padding or unread header fields)."""
    whole = (smoke_run / "encoder.pt").read_bytes()
    original = raw(smoke_run / "encoder.pt")
    path = copy_of(smoke_run, "encoder.pt", tmp_path)
    outcomes = {"refused": 0, "same payload": 0}
    for at in np.random.default_rng(0).choice(len(whole), 150, replace=False):
        damaged = bytearray(whole)
        damaged[at] ^= 0xFF
        path.write_bytes(bytes(damaged))
        try:
            loaded = read_checkpoint(path, None)
        except CheckpointError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)
            outcomes["refused"] += 1
            continue
        assert same_payload(loaded, original), f"a flip at byte {at} loaded other weights"
        outcomes["same payload"] += 1
    assert outcomes["refused"] > 100, outcomes  # nearly every byte is payload


@pytest.mark.parametrize("name", ["encoder.pt", "policy.pt"])
def test_a_valid_archive_with_a_tensor_of_another_shape_is_refused(smoke_run, tmp_path, name):
    data = raw(smoke_run / name)
    key = next(iter(data["encoder"]))
    good = data["encoder"][key]
    data["encoder"][key] = torch.zeros(good.shape[0] + 1, *good.shape[1:])
    path = copy_of(smoke_run, name, tmp_path)
    torch.save(data, path)
    refused(path, "does not match the digest recorded")  # rewritten by hand: its digest is stale
    save_edited(data, path)  # a writer's bug: digest fits
    refused(path, f"tensor 'encoder.{key}' is {tuple(data['encoder'][key].shape)}", f"needs {tuple(good.shape)}")


@pytest.mark.slow
def test_a_snapshot_with_a_tensor_of_another_shape_is_refused_on_resume(tmp_path):
    run = tmp_path / "run"
    cfg = tiny_config("pixel-sac", steps=80, tensorboard=False)
    train(cfg, run)
    data = raw(run / "snapshot.pt")
    critic = data["agent"]["modules"]["critic"]
    key = next(k for k, v in critic.items() if v.ndim == 2)
    critic[key] = critic[key][:, :-1].clone()
    save_edited(data, run / "snapshot.pt")
    before = hashlib.sha256((run / "snapshot.pt").read_bytes()).hexdigest()
    with pytest.raises(CheckpointError) as err:
        train(replace(cfg, steps=160), run, resume=True)
    msg = str(err.value)
    assert "\n" not in msg and str(run / "snapshot.pt") in msg and f"agent.modules.critic.{key}" in msg, msg
    assert hashlib.sha256((run / "snapshot.pt").read_bytes()).hexdigest() == before


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_a_file_of_a_newer_format_version_is_refused(smoke_run, tmp_path, name):
    data = raw(smoke_run / name)
    data["format_version"] = FORMAT_VERSION + 1
    path = copy_of(smoke_run, name, tmp_path)
    save_edited(data, path)
    refused(path, f"format version {FORMAT_VERSION + 1} is newer", "upgrade cody_tools")


def test_the_cli_says_what_is_wrong_in_one_line(smoke_run, tmp_path):
    from typer.testing import CliRunner

    from cli import main as cli_main
    from helpers import one_line_error

    path = copy_of(smoke_run, "encoder.pt", tmp_path)
    path.write_bytes((smoke_run / "encoder.pt").read_bytes()[:5000])
    result = CliRunner().invoke(cli_main.app, ["inspect", str(path)])
    one_line_error(result, str(path), "truncated (5000 bytes")


def unsealed_copy(run: Path, name: str, tmp_path: Path) -> Path:
    """A copy of ``run``'s file as written before digests existed: the same payload, no digest."""
    path = copy_of(run, name, tmp_path)
    torch.save({k: v for k, v in raw(run / name).items() if k != DIGEST_KEY}, path)
    return path


@pytest.mark.parametrize("name", ["encoder.pt", "policy.pt"])
def test_a_file_without_a_digest_loads_and_says_so_once(smoke_run, tmp_path, name):
    path = unsealed_copy(smoke_run, name, tmp_path)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    with pytest.warns(CheckpointWarning) as caught:
        loaded = LOADERS[name](path)
        LOADERS[name](path)  # once per file, however often it is read
        assert describe_cody_file(path)
    assert len(caught) == 1, [str(w.message) for w in caught]
    msg = str(caught[0].message)
    assert "\n" not in msg and msg.startswith(f"{path}: records no payload digest"), msg
    assert loaded.meta["format_version"] == 1 and DIGEST_KEY not in loaded.meta
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before, f"loading {path} changed it"
    # a second old file gets its own warning
    (tmp_path / "other").mkdir()
    other = unsealed_copy(smoke_run, name, tmp_path / "other")
    with pytest.warns(CheckpointWarning, match=str(other)):
        LOADERS[name](other)


def test_the_cli_loads_a_file_without_a_digest_with_one_warning_line(smoke_run, tmp_path):
    from typer.testing import CliRunner

    from cli import main as cli_main

    path = unsealed_copy(smoke_run, "encoder.pt", tmp_path)
    result = CliRunner().invoke(cli_main.app, ["inspect", str(path)])
    assert result.exit_code == 0, result.output
    warned = [ln for ln in result.output.splitlines() if "payload digest" in ln]
    assert warned == [f"warning: {path}: records no payload digest (written before cody_tools recorded them), "
                      "so a damaged byte in it would go unnoticed; `python scripts/seal_checkpoints.py FOLDER` "
                      "records one"], result.output
    assert "Traceback" not in result.output and "cody encoder checkpoint" in result.output


@pytest.mark.slow
def test_a_snapshot_without_a_digest_still_resumes(tmp_path):
    """Runs that were going before digests existed continue (their snapshots have none)."""
    run = tmp_path / "run"
    cfg = tiny_config("pixel-sac", steps=80, tensorboard=False)
    train(cfg, run)
    data = raw(run / "snapshot.pt")
    torch.save({k: v for k, v in data.items() if k != DIGEST_KEY}, run / "snapshot.pt")
    with pytest.warns(CheckpointWarning, match="snapshot.pt: records no payload digest"):
        result = train(replace(cfg, steps=160), run, resume=True)
    assert result.env_step == 160
    assert raw(run / "snapshot.pt")[DIGEST_KEY] == payload_digest(raw(run / "snapshot.pt"))
