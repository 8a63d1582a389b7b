"""End-to-end training runs on tiny budgets: files, resume, run-folder rules, NaN stop."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

import cody_tools
from cody_tools import CheckpointError, NonFiniteLossError, UsageError, load_encoder, load_policy, train
from cody_tools.checkpoints import load_snapshot
from cody_tools.methods import METHODS
from helpers import Interrupt, interrupt_at, tiny_config

RUN_FILES = ["config.json", "train.csv", "eval.csv", "encoder.pt", "policy.pt", "snapshot.pt"]


def read_rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("method", sorted(METHODS))
def test_smoke_run_writes_every_file(method, tmp_path):
    result = train(tiny_config(method, steps=160), tmp_path / "run")
    run = result.run_dir
    for name in RUN_FILES:
        assert (run / name).is_file(), name
    assert list((run / "tb").glob("events.out.tfevents.*"))
    assert result.env_step == 160
    # two episodes of 80 env steps, evaluations at 0 and 160
    assert [int(r["step"]) for r in read_rows(run / "train.csv")] == [80, 160]
    evals = read_rows(run / "eval.csv")
    assert [int(r["step"]) for r in evals] == [0, 160]
    assert float(evals[-1]["return_mean"]) == pytest.approx(result.eval_return)
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["method"] == method and cfg["action_repeat"] == 8 and cfg["batch_size"] == 8
    info = json.loads((run / "run_info.json").read_text())
    assert {"cody_tools", "torch", "device_name", "commit", "modified"} <= set(info)
    enc = load_encoder(run / "encoder.pt")
    assert enc.meta["task"] == "cartpole-swingup" and enc.meta["method"] == method
    assert enc.meta["env_step"] == 160
    if METHODS[method].pixels:
        obs = torch.randint(0, 256, (3, 9, 84, 84), dtype=torch.uint8)
        assert enc.encode(obs).shape == (3, 16)
        assert enc.meta["arch"]["type"] == "pixel"
    else:
        assert enc.meta["arch"]["type"] == "identity"
    assert ("transition" in enc.meta["extras"]) == METHODS[method].uses_dynamics
    policy = load_policy(run / "policy.pt")
    assert policy.meta["env_step"] == 160


def test_losses_are_logged_after_updates_start(tmp_path):
    run = train(tiny_config("cody", steps=160), tmp_path / "run").run_dir
    rows = read_rows(run / "train.csv")
    # the first episode (env steps 0-80) overlaps the 40 random steps, then updates run
    for name in ["losses/critic", "losses/mvmi", "losses/tmi", "losses/pred", "losses/aux_total"]:
        assert all(r[name] != "" and abs(float(r[name])) < float("inf") for r in rows), name


def test_resume_after_interruption_has_no_duplicate_rows(tmp_path):
    run = tmp_path / "run"
    cfg = tiny_config("cody", steps=320)
    with pytest.raises(Interrupt):
        train(cfg, run, callback=interrupt_at(240))
    # the episode ending at 240 was logged after the last snapshot (160)
    assert [int(r["step"]) for r in read_rows(run / "train.csv")] == [80, 160, 240]
    snap = load_snapshot(run / "snapshot.pt")
    assert snap["env_step"] == 160
    saved_replay_n = snap["replay"]["n"]
    result = train(cfg, run, resume=True)
    assert result.env_step == 320
    assert [int(r["step"]) for r in read_rows(run / "train.csv")] == [80, 160, 240, 320]
    assert [int(r["step"]) for r in read_rows(run / "eval.csv")] == [0, 160, 320]
    episodes = [int(r["episode"]) for r in read_rows(run / "train.csv")]
    assert episodes == sorted(set(episodes))
    final = load_snapshot(run / "snapshot.pt")
    assert final["env_step"] == 320 and final["agent"]["num_updates"] > snap["agent"]["num_updates"]
    # items held: one per transition (env steps / repeat 8) plus each episode's first frame
    # (begun at env steps 0, 80, 160, 240 and 320): the resume continues the episode begun at 160,
    # it does not begin another
    assert saved_replay_n == 160 // 8 + 3 and final["replay"]["n"] == 320 // 8 + 5


def test_resume_restores_replay_and_agent(tmp_path):
    run = tmp_path / "run"
    cfg = tiny_config("curl", steps=160)
    train(cfg, run)
    snap = load_snapshot(run / "snapshot.pt")
    from cody_tools.train import Trainer, resolve_task_settings
    trainer = Trainer(resolve_task_settings(cfg)[2], run, resume=True)
    try:
        assert trainer.env_step == 160
        assert len(trainer.replay) == 20  # 160 env steps / action repeat 8
        restored = trainer.agent.state_dict()["modules"]["encoder"]
        for k, v in snap["agent"]["modules"]["encoder"].items():
            assert torch.equal(restored[k], v)
    finally:
        trainer.close()


def test_existing_run_folder_is_never_overwritten(tmp_path):
    run = tmp_path / "run"
    train(tiny_config("pixel-sac", steps=80), run)
    before = (run / "encoder.pt").read_bytes()
    with pytest.raises(UsageError, match="already exists"):
        train(tiny_config("pixel-sac", steps=80), run)
    assert (run / "encoder.pt").read_bytes() == before
    train(tiny_config("pixel-sac", steps=80, seed=4), run, force=True)
    assert json.loads((run / "config.json").read_text())["seed"] == 4


def test_resume_needs_a_snapshot_and_the_same_config(tmp_path):
    with pytest.raises(UsageError, match="snapshot.pt"):
        train(tiny_config(), tmp_path / "missing", resume=True)
    run = tmp_path / "run"
    train(tiny_config("pixel-sac", steps=80), run)
    with pytest.raises(UsageError, match="method"):
        train(tiny_config("cody", steps=160), run, resume=True)


def test_non_finite_loss_stops_with_its_name_and_step(tmp_path, monkeypatch):
    import dataclasses

    from cody_tools.losses import OBJECTIVES

    real = OBJECTIVES["pred"]
    calls = {"n": 0}

    def poisoned(head, x):
        calls["n"] += 1
        loss = real.loss(head, x)
        return loss * float("nan") if calls["n"] >= 3 else loss

    monkeypatch.setitem(OBJECTIVES, "pred", dataclasses.replace(real, loss=poisoned))
    run = tmp_path / "run"
    with pytest.raises(NonFiniteLossError) as info:
        train(tiny_config("cody", steps=320), run)
    # updates start at env step 40 (after the random steps): the 3rd is at 40 + 2 * 8
    assert info.value.step == 56
    assert "losses/pred" in info.value.loss
    assert "non-finite" in str(info.value) and "56" in str(info.value)
    # the checkpoint of the step-0 evaluation is intact
    assert load_encoder(run / "encoder.pt").meta["env_step"] == 0


def test_bad_config_values_are_usage_errors(tmp_path):
    with pytest.raises(UsageError, match="--steps must be at least 0, got -5"):
        train(tiny_config(steps=-5), tmp_path / "a")
    with pytest.raises(UsageError, match="unknown method 'cdy'"):
        train(tiny_config("cdy"), tmp_path / "b")
    with pytest.raises(ValueError, match="walker-wlak"):
        train(tiny_config(task="walker-wlak"), tmp_path / "c")
    assert not (tmp_path / "a").exists()


def test_public_api_is_exported():
    for name in ["train", "make_config", "load_encoder", "load_policy", "CheckpointError"]:
        assert hasattr(cody_tools, name)
    assert issubclass(CheckpointError, ValueError)


@pytest.mark.slow
def test_killed_cli_run_resumes(tmp_path):
    """SIGKILL a real `cody train` process after its first snapshot, then --resume it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    exe = Path(sys.executable).parent / "cody"
    if not exe.exists():
        pytest.skip("package not installed as a console script")
    run = tmp_path / "run"
    args = [str(exe), "train", "--method", "non-mv", "--steps", "640", "--episode-length", "80",
            "--init-steps", "40", "--eval-every", "160", "--eval-episodes", "1", "--batch-size", "8",
            "--replay-capacity", "1000", "--no-progress", "--hidden-dim", "32", "--num-filters", "8",
            "--transition-hidden-dim", "32", "--latent-dim", "16", "--video-every", "0", "--no-tensorboard",
            "--run-dir", str(run)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600  # a generous bound: a loaded 2-core machine is slow, not wrong
    try:
        while True:
            snap = run / "snapshot.pt"
            if snap.exists() and (run / "train.csv").exists() and \
                    any(int(r["step"]) > 160 for r in read_rows(run / "train.csv")):
                break
            if proc.poll() is not None:
                pytest.fail("the run ended before it could be killed")
            if time.time() > deadline:
                pytest.fail("no snapshot past env step 160 within 600 s")
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    killed_at = load_snapshot(run / "snapshot.pt")["env_step"]
    assert 0 < killed_at < 640
    out = subprocess.run(args + ["--resume"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    steps = [int(r["step"]) for r in read_rows(run / "train.csv")]
    assert steps == list(range(80, 641, 80))
    assert [int(r["step"]) for r in read_rows(run / "eval.csv")] == list(range(0, 641, 160))
