"""scripts/campaign/ (#41's runs outside the checkout): which command each script runs, when it
says a run is done, and what it refuses to commit. A stand-in `cody` in a temporary campaign
folder records its arguments; the scripts' own logic is what runs."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts" / "campaign"
GIT_ENV = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}
STAND_IN = '#!/bin/bash\necho "$OMP_NUM_THREADS $*" >> "$(dirname "$0")/calls.txt"\nexit ${CODY_RC:-0}\n'


def _run(script: str, *args: str, cwd: Path, campaign: Path, **env: str) -> subprocess.CompletedProcess:
    full = {**os.environ, **GIT_ENV, "CAMPAIGN": str(campaign), **env}
    return subprocess.run(["bash", str(SCRIPTS / script), *args], cwd=cwd, env=full, capture_output=True,
                          text=True, timeout=60)


@pytest.fixture
def campaign(tmp_path: Path) -> Path:
    """A campaign folder whose src/.venv/bin/cody only records how it was called."""
    cody = tmp_path / "src" / ".venv" / "bin" / "cody"
    cody.parent.mkdir(parents=True)
    cody.write_text(STAND_IN)
    cody.chmod(0o755)
    return tmp_path


def _calls(campaign: Path) -> list[str]:
    path = campaign / "src" / ".venv" / "bin" / "calls.txt"
    return path.read_text().splitlines() if path.exists() else []


def _fake_run(folder: Path, steps: int, last: int) -> None:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"steps": steps}))
    rows = "".join(f"{s},{100 + s / 1000},1.0,5,1.0\n" for s in range(0, last + 1, 5000))
    (folder / "eval.csv").write_text("step,return_mean,return_std,episodes,wall_time\n" + rows)
    for name in ("run_info.json", "train.csv", "source.json", "encoder.pt", "policy.pt"):
        (folder / name).write_text("{}")


SCRIPT_NAMES = ["frozen_arms.sh", "scratch_arms.sh", "source.sh", "commit_arm.sh", "commit_source.sh"]


@pytest.mark.parametrize("script", SCRIPT_NAMES)
def test_scripts_without_arguments_print_their_usage_and_exit_2(script, campaign):
    out = _run(script, cwd=campaign, campaign=campaign)
    assert out.returncode == 2
    assert "usage: " + script in out.stdout


def test_source_starts_a_new_run_then_resumes_it_then_says_done(campaign):
    out = _run("source.sh", "curl", "+2 hours", "2", cwd=campaign, campaign=campaign)
    assert out.returncode == 0, out.stdout + out.stderr
    threads, args = _calls(campaign)[0].split(" ", 1)
    assert threads == "2"
    assert args.startswith("train --task cartpole-balance --method curl --preset cpu --seed 1 "
                           "--run-dir runs/cartpole-balance-curl-fp32 --time-limit ")
    limit = int(args.rsplit(" ", 1)[1].rstrip("s"))
    assert 7100 < limit <= 7200

    run = campaign / "runs" / "cartpole-balance-curl-fp32"
    _fake_run(run, steps=100_000, last=45_000)
    (run / "snapshot.pt").write_text("")
    _run("source.sh", "curl", "+1 hour", cwd=campaign, campaign=campaign)
    threads, args = _calls(campaign)[1].split(" ", 1)
    assert threads == "1" and "--run-dir runs/cartpole-balance-curl-fp32 --resume --time-limit" in args
    assert "--method" not in args

    with (run / "eval.csv").open("a") as f:
        f.write("".join(f"{s},900,1.0,5,1.0\n" for s in range(50_000, 100_001, 5000)))
    out = _run("source.sh", "curl", "+1 hour", cwd=campaign, campaign=campaign)
    assert out.returncode == 0 and "done already" in out.stdout
    assert len(_calls(campaign)) == 2


def test_source_refuses_a_stop_time_less_than_5_minutes_away(campaign):
    out = _run("source.sh", "curl", "+3 minutes", cwd=campaign, campaign=campaign)
    assert out.returncode == 1 and "not started" in out.stdout
    assert _calls(campaign) == []


def test_frozen_arms_skips_finished_seeds_and_stops_after_a_time_limit_exit(campaign):
    source = campaign / "src" / "checkpoints" / "campaign" / "cartpole-balance-curl-fp32"
    source.mkdir(parents=True)
    (source / "encoder.pt").write_text("")
    _fake_run(campaign / "runs" / "transfer-curl-fp32" / "seed1" / "transfer", steps=100_000, last=100_000)
    out = _run("frozen_arms.sh", "curl-fp32", "src/checkpoints/campaign/cartpole-balance-curl-fp32", "+1 hour",
               cwd=campaign, campaign=campaign, CODY_RC="75")
    assert "seed 1: done already" in out.stdout
    calls = _calls(campaign)
    assert len(calls) == 1, "after seed 2 stops itself (exit 75), seed 3 must not start"
    assert "--ckpt src/checkpoints/campaign/cartpole-balance-curl-fp32" in calls[0]
    assert "--seed 2 --run-dir runs/transfer-curl-fp32" in calls[0] and "--resume" in calls[0]


def test_frozen_arms_trains_in_bfloat16_only_with_amp_1(campaign):
    source = campaign / "src" / "checkpoints" / "cartpole-balance-cody"
    source.mkdir(parents=True)
    (source / "encoder.pt").write_text("")
    for env in ({}, {"AMP": "0"}, {"AMP": "1"}):
        _run("frozen_arms.sh", "cody", "src/checkpoints/cartpole-balance-cody", "+1 hour", "4",
             cwd=campaign, campaign=campaign, CODY_RC="75", **env)
    calls = _calls(campaign)
    assert len(calls) == 3 and ["--amp" in c for c in calls] == [False, False, True]
    assert "--seed 4 --amp --run-dir runs/transfer-cody --time-limit" in calls[2]


def test_scratch_arms_start_in_bfloat16_resume_from_a_snapshot_and_skip_finished_seeds(campaign):
    out = _run("scratch_arms.sh", "pixel-sac", "+2 hours", "4", cwd=campaign, campaign=campaign, CODY_RC="75")
    assert "exit 75" in out.stdout, out.stdout + out.stderr
    threads, args = _calls(campaign)[0].split(" ", 1)
    assert threads == "1"
    assert args.startswith("train --task cartpole-swingup --method pixel-sac --preset cpu --amp --seed 4 "
                           "--run-dir runs/scratch-pixel-sac/seed4 --time-limit ")

    run = campaign / "runs" / "scratch-pixel-sac"
    _fake_run(run / "seed4", steps=100_000, last=30_000)
    (run / "seed4" / "snapshot.pt").write_text("")
    _run("scratch_arms.sh", "pixel-sac", "+2 hours", cwd=campaign, campaign=campaign, CODY_RC="75")
    calls = _calls(campaign)
    assert len(calls) == 2, "after seed 4 stops itself (exit 75), seed 5 must not start"
    assert "train --run-dir runs/scratch-pixel-sac/seed4 --resume --time-limit" in calls[1]
    assert "--amp" not in calls[1], "a resumed run keeps the config it was started with"

    with (run / "seed4" / "eval.csv").open("a") as f:
        f.write("".join(f"{s},300,1.0,5,1.0\n" for s in range(35_000, 100_001, 5000)))
    out = _run("scratch_arms.sh", "pixel-sac", "+2 hours", cwd=campaign, campaign=campaign)
    assert "seed 4: done already" in out.stdout
    assert "--seed 5 --run-dir runs/scratch-pixel-sac/seed5" in _calls(campaign)[2]


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, env={**os.environ, **GIT_ENV}, check=True, capture_output=True,
                          text=True).stdout


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    repo = tmp_path / "checkout"
    repo.mkdir()
    _git(repo, "init", "-q")
    _git(repo, "commit", "-q", "--allow-empty", "-m", "start")
    return repo


def test_commit_arm_refuses_an_unfinished_seed_and_commits_a_finished_one(campaign, checkout):
    run = campaign / "runs" / "transfer-curl-fp32"
    _fake_run(run / "seed1" / "transfer", steps=100_000, last=60_000)
    out = _run("commit_arm.sh", "curl-fp32", "1", cwd=checkout, campaign=campaign)
    assert out.returncode == 1 and "last evaluation at step 60000, not 100000" in out.stdout
    assert not (checkout / "docs").exists()

    _fake_run(run / "seed2" / "transfer", steps=100_000, last=100_000)
    out = _run("commit_arm.sh", "curl-fp32", "2", cwd=checkout, campaign=campaign)
    assert out.returncode == 0, out.stdout + out.stderr
    files = _git(checkout, "show", "--name-only", "--format=%s", "HEAD").split()
    assert "docs/results/transfer-cartpole/frozen-curl-fp32/seed2/transfer/eval.csv" in files
    assert not any(f.endswith(".pt") for f in files), "an arm ships its small files only"
    assert "(last evaluation 200)" in _git(checkout, "log", "-1", "--format=%s")


def test_commit_source_copies_the_checkpoints_too(campaign, checkout):
    _fake_run(campaign / "runs" / "cartpole-balance-curl-fp32", steps=100_000, last=100_000)
    out = _run("commit_source.sh", "curl", cwd=checkout, campaign=campaign)
    assert out.returncode == 0, out.stdout + out.stderr
    files = set(_git(checkout, "show", "--name-only", "--format=", "HEAD").split())
    names = ("encoder.pt", "policy.pt", "config.json", "run_info.json", "eval.csv", "train.csv")
    assert files == {f"checkpoints/campaign/cartpole-balance-curl-fp32/{n}" for n in names}


def test_commit_arm_commits_a_scratch_seed_into_its_scratch_folder(campaign, checkout):
    _fake_run(campaign / "runs" / "scratch-cody" / "seed4", steps=100_000, last=95_000)
    out = _run("commit_arm.sh", "scratch-cody", "4", cwd=checkout, campaign=campaign)
    assert out.returncode == 1 and "not 100000" in out.stdout

    _fake_run(campaign / "runs" / "scratch-cody" / "seed5", steps=100_000, last=100_000)
    out = _run("commit_arm.sh", "scratch-cody", "5", cwd=checkout, campaign=campaign)
    assert out.returncode == 0, out.stdout + out.stderr
    files = set(_git(checkout, "show", "--name-only", "--format=", "HEAD").split())
    names = ("config.json", "run_info.json", "train.csv", "eval.csv")
    assert files == {f"docs/results/transfer-cartpole/scratch-cody/seed5/{n}" for n in names}
    assert _git(checkout, "log", "-1", "--format=%s").startswith("#41: cody from scratch -> cartpole-swingup, seed 5")
