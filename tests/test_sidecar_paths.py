"""An external encoder's sidecar names only a network file beside it: a path that leaves its folder
is refused, even when a network file is there."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.encoders import open_encoder
from cody_tools.errors import CheckpointError
from cody_tools.external import export_encoder, load_external
from helpers import one_line_error
from tiny_external import TINY_META, Tiny

META = dict(TINY_META, source="tests/test_sidecar_paths.py")


@pytest.fixture(scope="module")
def sidecar(tmp_path_factory) -> Path:
    """tiny.json + tiny.pt in ``enc/``, and a copy of the network outside that folder."""
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("sidecar")
    side = export_encoder(Tiny(), torch.rand(2, 3, 16, 16), META, root / "enc" / "tiny.pt", format="torchscript")
    shutil.copy(root / "enc" / "tiny.pt", root / "outside.pt")
    (root / "enc" / "sub").mkdir()
    shutil.copy(root / "enc" / "tiny.pt", root / "enc" / "sub" / "tiny.pt")
    return side


def test_a_network_beside_the_sidecar_loads(sidecar):
    assert load_external(sidecar).encoder is not None
    assert json.loads(sidecar.read_text())["file"] == "tiny.pt"


@pytest.mark.parametrize("name", ["../outside.pt", "OUTSIDE_ABSOLUTE", "sub/tiny.pt", "./../outside.pt", "..", ""])
def test_a_file_outside_the_sidecars_folder_is_refused(sidecar, tmp_path, name):
    if name == "OUTSIDE_ABSOLUTE":
        name = str(sidecar.parent.parent / "outside.pt")
    assert name == "" or (sidecar.parent / name).exists()  # the file is there: the path alone is refused
    bad = sidecar.parent / "bad.json"
    bad.write_text(json.dumps({**json.loads(sidecar.read_text()), "file": name}))
    for load in (load_external, open_encoder):
        with pytest.raises(CheckpointError) as err:
            load(bad)
        msg = str(err.value)
        assert "\n" not in msg and str(bad) in msg and repr(name) in msg, msg
        assert "may only name a network file in its own folder" in msg
    one_line_error(CliRunner().invoke(app, ["inspect", str(bad)]), str(bad), "may only name a network file")
