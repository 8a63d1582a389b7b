"""The JSON files cody reads (an external encoder's sidecar, a run's config.json and run_info.json):
a field of the wrong type, an empty file or malformed JSON is refused when the file is read, in one
line naming the file and what is wrong; the CLI exits 2 with that line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools import runs
from cody_tools.encoders import describe, open_encoder
from cody_tools.errors import CheckpointError, UsageError
from cody_tools.external import export_encoder, load_external
from helpers import one_line_error
from tiny_external import TINY_META, Tiny

runner = CliRunner()
SHIPPED = Path(__file__).resolve().parent.parent / "checkpoints" / "cartpole-balance-cody"
META = dict(TINY_META, source="tests/test_json_files.py")


@pytest.fixture(scope="module")
def sidecar(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("json") / "enc"
    return export_encoder(Tiny(), torch.rand(2, 3, 16, 16), META, folder / "tiny.pt", format="torchscript")


def beside(sidecar: Path, folder: Path, name: str = "bad") -> Path:
    """A copy of the sidecar's network as ``folder/<name>.pt``; the sidecar to write is ``<name>.json``."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(sidecar.with_suffix(".pt"), folder / f"{name}.pt")
    return folder / f"{name}.json"


def refused_everywhere(path: Path, *needles: str) -> str:
    """Each way of opening ``path`` refuses it with the same one line; `cody inspect` exits 2 with it."""
    messages = set()
    for load in (load_external, open_encoder, describe):
        with pytest.raises(CheckpointError) as err:
            load(path)
        messages.add(str(err.value))
    assert len(messages) == 1, messages
    msg = messages.pop()
    assert "\n" not in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)
    one_line_error(runner.invoke(app, ["inspect", str(path)]), *needles)
    return msg


# sidecar fields of the wrong type or value ---------------------------------------------------------
BAD_FIELDS = [
    ("frame_stack", True, "a positive integer"),
    ("frame_stack", 0, "a positive integer"),
    ("image_size", 16.0, "a positive integer"),
    ("latent_dim", "4", "a positive integer"),
    ("camera", "0", "an integer >= 0"),
    ("camera", -1, "an integer >= 0"),
    ("camera", False, "an integer >= 0"),
    ("name", ["tiny", "other"], "a non-empty string"),
    ("name", "", "a non-empty string"),
    ("task", 5, "a non-empty string"),
    ("source", {"repo": "x"}, "a string"),
    ("input", ["uint8"], "one of uint8, float01"),
    ("channel_order", 1, "one of rgb, bgr"),
    ("format_version", "2", "an integer"),
    ("network", ["export"], "one of torchscript, export"),
]


@pytest.mark.parametrize("field,value,allowed", BAD_FIELDS, ids=[f"{f}={json.dumps(v)}" for f, v, _ in BAD_FIELDS])
def test_a_sidecar_field_of_the_wrong_type_or_value_is_refused_when_read(sidecar, tmp_path, field, value, allowed):
    bad = beside(sidecar, tmp_path)
    bad.write_text(json.dumps({**json.loads(sidecar.read_text()), "file": "bad.pt", field: value}))
    msg = refused_everywhere(bad, str(bad), f"{field} must be {allowed}", f"got {json.dumps(value)}")
    assert msg.startswith(f"{bad}: "), msg
    # named by its network file, the same
    with pytest.raises(CheckpointError, match=f"{field} must be"):
        open_encoder(bad.with_suffix(".pt"))


def test_a_sidecar_without_a_required_field_says_which(sidecar, tmp_path):
    bad = beside(sidecar, tmp_path)
    data = {k: v for k, v in json.loads(sidecar.read_text()).items() if k not in ("latent_dim", "task")}
    bad.write_text(json.dumps({**data, "file": "bad.pt"}))
    refused_everywhere(bad, str(bad), "lacks the field(s) task, latent_dim")


def test_python_callers_get_the_same_checks(tmp_path):
    with pytest.raises(UsageError, match="external encoder camera must be an integer >= 0.*got '0'"):
        export_encoder(Tiny(), torch.rand(2, 3, 16, 16), dict(META, camera="0"), tmp_path / "x.pt")
    with pytest.raises(UsageError, match="frame_stack must be a positive integer, got True"):
        export_encoder(Tiny(), torch.rand(2, 3, 16, 16), dict(META, frame_stack=True), tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()


# empty or malformed sidecars ---------------------------------------------------------------------
BROKEN = {
    "empty": (b"", "is empty (0 bytes)"),
    "blank": (b"  \n", "is empty (3 bytes)"),
    "cut short": (b'{"format": "cody_tools.external_encoder", ', "is not valid JSON (Expecting property name"),
    "not json": (b"format: yes\n", "is not valid JSON (Expecting value at line 1, column 1)"),
    "a list": (b"[1, 2]", "holds a JSON list, expected an object of fields"),
    "a string": (b'"tiny"', "holds a JSON str, expected an object of fields"),
    "not utf-8": (b'{"name": "\xff"}', "is not UTF-8 text (byte 10)"),
}


@pytest.mark.parametrize("case", BROKEN)
def test_an_empty_or_malformed_sidecar_is_one_line(sidecar, tmp_path, case):
    content, words = BROKEN[case]
    bad = beside(sidecar, tmp_path)
    bad.write_bytes(content)
    refused_everywhere(bad, f"{bad}: {words}")
    # named by its network file: the sidecar beside it is still read, and refused the same way
    with pytest.raises(CheckpointError, match="^" + str(bad)):
        open_encoder(bad.with_suffix(".pt"))
    one_line_error(runner.invoke(app, ["inspect", str(bad.with_suffix(".pt"))]), f"{bad}: {words}")


def test_a_json_file_that_is_not_a_sidecar_says_so(tmp_path):
    path = tmp_path / "config.json"
    shutil.copy(SHIPPED / "config.json", path)
    with pytest.raises(CheckpointError, match="config.json: not an external-encoder sidecar"):
        open_encoder(path)
    one_line_error(runner.invoke(app, ["inspect", str(path)]), str(path), "not an external-encoder sidecar")
    # JSON beside a network file that is not a sidecar leaves the file to the cody reader
    assert open_encoder(SHIPPED).kind == "cody"


# a run folder's config.json and run_info.json ----------------------------------------------------
def report_root(tmp_path: Path) -> Path:
    """A report root holding one run folder (config.json, eval.csv, run_info.json of the shipped run)."""
    folder = tmp_path / "root" / "cartpole-balance-cody-seed1"
    folder.mkdir(parents=True)
    for name in ("config.json", "eval.csv", "run_info.json"):
        shutil.copy(SHIPPED / name, folder / name)
    return folder


@pytest.mark.parametrize("name", [runs.CONFIG, runs.RUN_INFO])
@pytest.mark.parametrize("case", ["empty", "cut short", "a list", "not utf-8"])
def test_an_empty_or_malformed_run_json_is_one_line(tmp_path, name, case):
    content, words = BROKEN[case]
    folder = report_root(tmp_path)
    (folder / name).write_bytes(content)
    with pytest.raises(UsageError) as err:
        runs.read_json(folder, name)
    assert str(err.value).startswith(f"{folder / name}: {words}") and "\n" not in str(err.value)
    one_line_error(runner.invoke(app, ["report", str(folder.parent), "--out", str(tmp_path / "out")]),
                   f"{folder / name}: {words}")


def test_a_resumed_run_with_a_malformed_config_json_is_one_line(tmp_path):
    from cody_tools.train import load_run_config

    folder = tmp_path / "run"
    folder.mkdir()
    (folder / runs.CONFIG).write_text('{"task": "cartpole-balance",')
    with pytest.raises(UsageError, match=f"^{folder / runs.CONFIG}: is not valid JSON"):
        load_run_config(folder)
