"""A write that cannot complete, made real with a file-size limit (RLIMIT_FSIZE) on the writer's
process: the previous snapshot and checkpoints stay intact, the partial file goes, the run
stops in one line naming the path and what it needed, and --resume continues afterwards."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from cody_tools import load_encoder, load_policy, runs, train
from cody_tools.checkpoints import load_snapshot
from helpers import tiny_config

pytestmark = pytest.mark.usefixtures("one_thread")
ROOT = Path(__file__).resolve().parent.parent
# the child ignores SIGXFSZ, so a write past the limit raises EFBIG instead of killing it
LIMITED = ("import resource, signal, sys\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
           "hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]\n"
           "resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), hard))\n")
SAVE = LIMITED + ("import torch\nfrom cody_tools.checkpoints import save_files\n"
                  "payload = {'format': 'x', 'a': torch.ones(int(sys.argv[3]), dtype=torch.uint8)}\n"
                  "save_files([(sys.argv[2], payload)])\n")
CODY = LIMITED + "sys.argv = ['cody'] + sys.argv[2:]\nfrom cli.main import main\nmain()\n"


def limited(script: str, limit: int, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, "-c", script, str(limit), *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def test_a_write_past_the_limit_keeps_the_previous_file_and_names_what_it_needed(tmp_path):
    path = tmp_path / "state.pt"
    torch.save({"format": "x", "a": torch.zeros(1000, dtype=torch.uint8)}, path)
    before = path.read_bytes()
    out = limited(SAVE, 500_000, str(path), str(2_000_000))
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert f"could not write {path}: File too large after " in last and "of the about 2.0 MB it needs" in last, last
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.pt"], "the partial file was left"
    assert limited(SAVE, 5_000_000, str(path), str(2_000_000)).returncode == 0  # under the limit it writes
    assert torch.load(path, weights_only=True)["a"].numel() == 2_000_000


@pytest.mark.slow
def test_a_snapshot_past_the_limit_stops_the_run_and_resume_continues(tmp_path):
    run = tmp_path / "run"
    cfg = tiny_config("pixel-sac", steps=160, tensorboard=False)
    train(cfg, run)
    names = (runs.ENCODER, runs.POLICY, runs.SNAPSHOT)
    before = {n: (run / n).read_bytes() for n in names}
    # above every other file the run writes (episode files included), below the snapshot of the
    # evaluation at 320 (about as large as that of 160: it holds no completed episode)
    limit = len(before[runs.SNAPSHOT]) - 10_000
    assert max(len(before[runs.ENCODER]), len(before[runs.POLICY])) < limit
    out = limited(CODY, limit, "train", "--run-dir", str(run), "--resume", "--steps", "320", "--no-progress")
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 1 and len(lines) == 1, out.stderr
    assert lines[0].startswith(f"error: could not write {run / runs.SNAPSHOT}: File too large after "), lines[0]
    assert "it needs" in lines[0] and "--resume" in lines[0]
    # all or nothing: the three files of step 160, byte for byte, and no partial file
    assert {n: (run / n).read_bytes() for n in names} == before
    assert not [p.name for p in run.rglob("*.tmp")]
    assert load_snapshot(run / runs.SNAPSHOT)["env_step"] == 160
    assert load_encoder(run / runs.ENCODER).meta["env_step"] == 160
    assert load_policy(run / runs.POLICY).meta["env_step"] == 160
    result = train(replace(cfg, steps=320), run, resume=True)
    assert result.env_step == 320
    assert [r["step"] for r in runs.read_eval(run)] == [0, 160, 320]
    assert load_snapshot(run / runs.SNAPSHOT)["env_step"] == 320
