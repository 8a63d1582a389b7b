"""One writer per run folder: a second process is refused naming the first's pid; a killed
writer's lock is taken over with a note. Every writer here is a real second process."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cody_tools import UsageError, runs, train
from cody_tools.errors import RunLockedError
from cody_tools.fileio import JOURNAL_SUFFIX, TMP_SUFFIX
from cody_tools.train import run_train
from cody_tools.train_command import TrainCommand
from cody_tools.transfer import TransferConfig, run_transfer
from helpers import tiny_config

ROOT = Path(__file__).resolve().parent.parent
HOLD = ("import contextlib, sys, time\nfrom cody_tools import runs\nwith contextlib.ExitStack() as stack:\n"
        "    for folder in sys.argv[1:]:\n        stack.enter_context(runs.writer_lock(folder))\n"
        "    print('held', flush=True)\n    time.sleep(600)\n")


def holder(*folders: Path) -> subprocess.Popen:
    """Another process that holds the writer lock of each folder until killed."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, *map(str, folders)], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT)
    assert proc.stdout.readline().strip() == "held"
    return proc


def kill9(proc: subprocess.Popen) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.fixture(scope="module")
def held(tmp_path_factory):
    """A run folder and a transfer seed folder, both written by one other live process (the
    last test kills it: starting a process that imports torch is most of these tests' time)."""
    folder = tmp_path_factory.mktemp("lock") / "run"
    folder.mkdir()
    (folder / "eval.csv").write_text("step\n0\n")
    seed = runs.transfer_arm(folder.parent / "t", 1, "transfer").parent
    proc = holder(folder, seed)
    yield folder, seed, proc
    if proc.poll() is None:
        kill9(proc)


def test_a_second_writer_is_refused_naming_the_folder_and_the_pid(held):
    folder, _, proc = held
    for kwargs in ({}, {"resume": True}, {"force": True}):
        with pytest.raises(RunLockedError) as err:
            train(tiny_config(steps=80), folder, **kwargs)
        msg = str(err.value)
        assert isinstance(err.value, UsageError) and "\n" not in msg
        assert f"run folder {folder} is being written by another process (pid {proc.pid}" in msg, msg
    assert (folder / "eval.csv").read_text() == "step\n0\n", "--force removed a live run's files"


def test_a_transfer_on_a_seed_folder_being_written_is_refused(held):
    _, seed, proc = held
    cfg = TransferConfig(src="cartpole-balance", dst="cartpole-swingup", run_dir=str(seed.parent),
                         preset="smoke", steps=80, progress=False)
    with pytest.raises(RunLockedError, match=f"run folder {seed} is being written by another process "
                                             f"\\(pid {proc.pid}"):
        run_transfer(cfg)
    assert sorted(p.name for p in seed.iterdir()) == [runs.WRITER_LOCK]


def test_a_killed_writers_lock_is_taken_over_with_a_note(held, capsys):
    folder, _, proc = held
    kill9(proc)
    left = json.loads((folder / runs.WRITER_LOCK).read_text())
    assert left["pid"] == proc.pid  # kill -9 left the file behind
    with runs.writer_lock(folder) as existed:
        assert existed
        assert json.loads((folder / runs.WRITER_LOCK).read_text())["pid"] == os.getpid()
    err = capsys.readouterr().err
    assert f"took over the lock left by pid {proc.pid}" in err and str(folder) in err and err.count("\n") == 1
    assert not (folder / runs.WRITER_LOCK).exists()  # a clean exit removes it
    with runs.writer_lock(folder):
        pass
    assert "took over" not in capsys.readouterr().err


def test_a_refused_run_leaves_no_folder_behind(tmp_path):
    with pytest.raises(UsageError, match="cannot resume"):
        train(tiny_config(steps=80), tmp_path / "missing", resume=True)
    assert not (tmp_path / "missing").exists()


def test_a_resume_refused_by_the_lock_touches_none_of_the_writers_files(tmp_path):
    """`cody train --resume` beside a live writer changes nothing before the lock refuses it. It
    once completed the writer's journalled renames and removed its temporaries first (outside the
    lock), so the writer's own rename then failed and it crashed, freeing the lock for the resume."""
    folder = tmp_path / "run"
    folder.mkdir()
    runs.write_json(folder, runs.CONFIG, tiny_config(steps=80).to_dict())
    (folder / runs.SNAPSHOT).write_bytes(b"the writer's last snapshot")
    (folder / f".{runs.SNAPSHOT}.a1{TMP_SUFFIX}").write_bytes(b"a snapshot being written")
    (folder / f".{runs.ENCODER}.b2{TMP_SUFFIX}").write_bytes(b"an encoder written, its rename to come")
    journal = {"renames": [[f".{runs.ENCODER}.b2{TMP_SUFFIX}", runs.ENCODER]]}
    (folder / f".{runs.ENCODER}{JOURNAL_SUFFIX}").write_text(json.dumps(journal))
    proc = holder(folder)
    try:
        before = {p.name: p.read_bytes() for p in folder.iterdir()}
        with pytest.raises(RunLockedError, match=f"being written by another process \\(pid {proc.pid}"):
            run_train(TrainCommand(resume=True, run_dir=str(folder)))
        assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    finally:
        kill9(proc)


def test_a_resume_without_a_snapshot_is_refused_before_the_lock(tmp_path):
    """No snapshot and no stopped write to complete one: refused at once, the folder as it was."""
    folder = tmp_path / "run"
    folder.mkdir()
    runs.write_json(folder, runs.CONFIG, tiny_config(steps=80).to_dict())
    with pytest.raises(UsageError, match=f"cannot resume: {folder / runs.SNAPSHOT} does not exist"):
        run_train(TrainCommand(resume=True, run_dir=str(folder)))
    assert sorted(p.name for p in folder.iterdir()) == [runs.CONFIG]
    (folder / f".{runs.ENCODER}{JOURNAL_SUFFIX}").write_text("{}")  # a stopped write: the locked prepare decides
    runs.check_resumable(folder)


def _rows(path: Path) -> list[int]:
    with path.open(newline="") as f:
        return [int(r["step"]) for r in csv.DictReader(f)]


@pytest.mark.slow
def test_two_cody_train_processes_then_kill_9_and_resume(tmp_path):
    """A real `cody train` writes; a second `cody train --resume` is refused; the first is
    killed with SIGKILL; --resume takes its lock over and continues from its snapshot."""
    run = tmp_path / "run"
    cody = [sys.executable, "-c", "import sys; from cli.main import main; sys.argv[0] = 'cody'; main()"]
    tiny = ["train", "--method", "pixel-sac", "--episode-length", "80", "--init-steps", "40", "--eval-every", "80",
            "--eval-episodes", "1", "--batch-size", "8", "--replay-capacity", "1000", "--no-progress",
            "--hidden-dim", "32", "--num-filters", "8", "--latent-dim", "16", "--video-every", "0",
            "--no-tensorboard", "--run-dir", str(run)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    first_log = tmp_path / "first.log"   # what the first run said, if it ended before it was killed
    with open(first_log, "w") as log:
        first = subprocess.Popen(cody + tiny + ["--steps", "100000"], cwd=ROOT, env=env,
                                 stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.time() + 240
        while not (run / runs.SNAPSHOT).exists():
            assert first.poll() is None and time.time() < deadline, "the first run did not write its snapshot"
            time.sleep(0.1)
        # (a new run and --force are refused the same way: the test above, in one process fewer)
        second = subprocess.run(cody + tiny + ["--steps", "160", "--resume"], cwd=ROOT, env=env,
                                capture_output=True, text=True, timeout=240)
        lines = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(lines) == 1, (
            f"the second run was not refused (exit {second.returncode}): {second.stderr[-1000:]}\n"
            f"the first, exit {first.poll()}, said: {first_log.read_text()[-2000:]}")
        assert f"run folder {run} is being written by another process (pid {first.pid}" in lines[0]
        assert first.poll() is None and (run / runs.SNAPSHOT).exists()
    finally:
        kill9(first)
    assert first.returncode == -signal.SIGKILL, f"the first run ended by itself: {first_log.read_text()[-2000:]}"
    from cody_tools.checkpoints import load_snapshot

    killed_at = int(load_snapshot(run / runs.SNAPSHOT)["env_step"])
    resumed = subprocess.run(cody + tiny + ["--steps", str(killed_at + 80), "--resume"], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stderr
    assert f"took over the lock left by pid {first.pid}" in resumed.stderr, resumed.stderr[-2000:]
    evals = _rows(run / runs.EVAL_CSV)
    assert evals == sorted(set(evals)) and evals[-1] == killed_at + 80
    assert not (run / runs.WRITER_LOCK).exists()
