"""A graceful stop (issue #38): a time limit, SIGTERM, SIGUSR1 or Ctrl-C ends a run with a snapshot
taken at once, mid-episode if need be, and a resume continues exactly as the uninterrupted run."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from helpers import tiny_config

from cody_cli.main import app
from cody_tools.checkpoints import load_snapshot
from cody_tools.errors import UsageError
from cody_tools.stopping import (EX_TEMPFAIL, StopRequest, continue_command, format_duration,
                                 parse_duration)
from cody_tools.train import train

pytestmark = pytest.mark.usefixtures("one_thread")

# every column but the wall-clock ones: what an exact resume must reproduce
CLOCKS = {"wall_time", "steps_per_s"}


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in r.items() if k not in CLOCKS} for r in csv.DictReader(f)]


def stop_at(stop: StopRequest, step: int):
    """A train callback that asks ``stop`` to stop once the run reaches env step ``step``."""
    def callback(env_step: int) -> None:
        if env_step >= step:
            stop.request("test")
    return callback


# --- durations --------------------------------------------------------------------------------
@pytest.mark.parametrize("text, seconds", [("2h45m", 9900), ("90m", 5400), ("3600s", 3600), ("1h30m15s", 5415),
                                           ("1.5h", 5400), ("45", 45), (" 10M ", 600)])
def test_durations_parse(text, seconds):
    assert parse_duration(text) == seconds
    assert parse_duration(format_duration(seconds)) == seconds


@pytest.mark.parametrize("text", ["", "2x", "h", "0", "0m", "-5m", "5m2h", "1d", "m30"])
def test_bad_durations_are_refused_by_name(text):
    with pytest.raises(UsageError, match=f"--time-limit '{text}' is not a duration"):
        parse_duration(text)


def test_cli_refuses_a_bad_or_too_short_time_limit(tmp_path):
    bad = CliRunner().invoke(app, ["train", "--time-limit", "2x", "--run-dir", str(tmp_path / "r")])
    assert bad.exit_code == 2 and "'2x' is not a duration" in bad.output
    short = CliRunner().invoke(app, ["train", "--time-limit", "2s", "--run-dir", str(tmp_path / "r")])
    assert short.exit_code == 2 and "leaves no room for the final snapshot" in short.output
    assert not (tmp_path / "r").exists()
    for cmd in (["transfer", "--src", "cartpole-balance", "--dst", "cartpole-swingup"],
                ["sweep", "--tasks", "cartpole-swingup", "--methods", "cody"]):
        out = CliRunner().invoke(app, [*cmd, "--time-limit", "soon"])
        assert out.exit_code == 2 and "'soon' is not a duration" in out.output, out.output


def test_continue_command_drops_force_and_adds_resume():
    assert continue_command(["train", "--task", "walker-walk", "--force", "--time-limit", "2h"]) == \
        "cody train --task walker-walk --time-limit 2h --resume"
    assert continue_command(["transfer", "--resume", "--run-dir", "a b"]) == "cody transfer --resume --run-dir 'a b'"


def test_a_limit_shorter_than_the_recorded_snapshot_is_refused():
    StopRequest(40.0).check_limit()  # room for the first snapshot's 2 s reckoning
    with pytest.raises(UsageError, match=r"--time-limit 40s leaves no room .* took 30.0 s to write last time; "
                                         r"give more than 45 s"):
        StopRequest(40.0).check_limit(recorded_snapshot_s=30.0)


def test_time_limit_keeps_room_for_the_step_and_the_snapshot():
    stop = StopRequest(100.0, start=time.time())
    assert not stop.due()
    stop.note_step(10.0)
    stop.note_snapshot(20.0)
    assert stop.reserve() == pytest.approx(10.0 + 1.5 * 20.0)
    assert not stop.due() and stop.due(upcoming_s=65.0)  # an evaluation that would not fit
    assert stop.reason.startswith("time limit")
    late = StopRequest(30.0, start=time.time() - 28.0)
    assert late.due()


# --- exact resumes, in process --------------------------------------------------------------------
def _stopped_then_resumed(cfg, run: Path, step: int) -> None:
    stop = StopRequest()
    result = train(cfg, run, callback=stop_at(stop, step), stop=stop)
    assert result.stopped == "test" and result.env_step < cfg.steps
    snap = load_snapshot(run / "snapshot.pt")
    assert snap["env_step"] == result.env_step
    done = train(cfg, run, resume=True)
    assert done.stopped is None and done.env_step == cfg.steps


@pytest.mark.parametrize("method, stop_step, why", [
    ("cody", 200, "mid-episode (episodes of 80 env steps)"),
    ("curl", 24, "during the 40 initial random steps"),
])
def test_stop_and_resume_equals_the_uninterrupted_run(tmp_path, method, stop_step, why):
    cfg = tiny_config(method, steps=320, tensorboard=False)
    train(cfg, tmp_path / "whole")
    _stopped_then_resumed(cfg, tmp_path / "parts", stop_step)
    snap_parts = load_snapshot(tmp_path / "parts" / "snapshot.pt")
    snap_whole = load_snapshot(tmp_path / "whole" / "snapshot.pt")
    for name in ("eval.csv", "train.csv"):
        assert rows(tmp_path / "parts" / name) == rows(tmp_path / "whole" / name), (why, name)
    assert snap_parts["replay"]["n"] == snap_whole["replay"]["n"]
    assert snap_parts["agent"]["num_updates"] == snap_whole["agent"]["num_updates"]


def test_a_snapshot_mid_episode_holds_the_episode(tmp_path):
    cfg = tiny_config("pixel-sac", steps=320, tensorboard=False)
    stop = StopRequest()
    train(cfg, tmp_path / "r", callback=stop_at(stop, 200), stop=stop)
    ep = load_snapshot(tmp_path / "r" / "snapshot.pt")["episode_in_progress"]
    # the episode began at env step 160; five agent steps of repeat 8 later the run stopped
    assert ep["start_step"] == 160 and tuple(ep["actions"].shape) == (5, 1)


def test_transfer_on_cached_latents_resumes_exactly(smoke_run, tmp_path):
    cfg = tiny_config("pixel-sac", steps=240, encoder_init=str(smoke_run / "encoder.pt"), freeze_encoder=True,
                      tensorboard=False)
    train(cfg, tmp_path / "whole")
    _stopped_then_resumed(cfg, tmp_path / "parts", 120)
    for name in ("eval.csv", "train.csv"):
        assert rows(tmp_path / "parts" / name) == rows(tmp_path / "whole" / name), name


def test_a_time_limit_stops_a_run_with_a_snapshot(tmp_path):
    cfg = tiny_config("pixel-sac", steps=100_000, tensorboard=False)
    t0 = time.time()
    result = train(cfg, tmp_path / "r", stop=StopRequest(8.0, start=t0))
    assert result.stopped == "time limit 8s" and 0 < result.env_step < 100_000
    assert time.time() - t0 < 8.0 + 5.0  # a loaded machine may overrun by a step, not by minutes
    assert load_snapshot(tmp_path / "r" / "snapshot.pt")["env_step"] == result.env_step


# --- real signals to a real `cody train` ------------------------------------------------------
TINY_ARGS = ["--method", "pixel-sac", "--steps", "100000", "--episode-length", "80", "--init-steps", "40",
             "--eval-every", "160", "--eval-episodes", "1", "--batch-size", "8", "--replay-capacity", "1000",
             "--no-progress", "--hidden-dim", "32", "--num-filters", "8", "--latent-dim", "16",
             "--video-every", "0", "--no-tensorboard"]


def _cody(run: Path, *extra: str) -> subprocess.Popen:
    exe = Path(sys.executable).parent / "cody"
    if not exe.exists():
        pytest.skip("package not installed as a console script")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    # a default SIGINT handler in the child, whatever this process ignores
    return subprocess.Popen([str(exe), "train", *TINY_ARGS, "--run-dir", str(run), *extra], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_snapshot(proc: subprocess.Popen, run: Path, past_step: int = 160) -> None:
    deadline = time.time() + 600  # a loaded 2-core machine is slow, not wrong
    while True:
        snap = run / "snapshot.pt"
        if snap.exists() and (run / "train.csv").exists():
            with (run / "train.csv").open() as f:
                if any(int(r["step"]) > past_step for r in csv.DictReader(f)):
                    return
        if proc.poll() is not None:
            pytest.fail(f"the run ended first: {proc.stderr.read()}")
        if time.time() > deadline:
            proc.kill()
            pytest.fail("no snapshot within 600 s")
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGUSR1, signal.SIGINT])
def test_a_signal_stops_with_exit_75_and_the_command_that_continues(tmp_path, signum):
    run = tmp_path / "run"
    proc = _cody(run)
    _wait_for_snapshot(proc, run)
    before = load_snapshot(run / "snapshot.pt")["env_step"]
    os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == EX_TEMPFAIL, err
    line = err.strip().splitlines()[-1]
    assert "stopped at env step" in line and "of 100,000" in line and signal.Signals(signum).name in line
    cont = line.split("continue with: ", 1)[1]
    assert cont.startswith("cody train ") and cont.endswith(" --resume")
    snap = load_snapshot(run / "snapshot.pt")
    assert snap["env_step"] > before  # taken at the stop, not at the last evaluation
    assert f"{snap['env_step']:,}" in line


# a `cody train` whose final snapshot waits 60 s first (a slow disk), so a second Ctrl-C lands in it
SLOW_FINAL_SNAPSHOT = """
import sys, time
from cody_tools.train import Trainer
real = Trainer._stopped
def slow(self, stop):
    time.sleep(60)
    return real(self, stop)
Trainer._stopped = slow
from cody_cli.main import run
sys.exit(run(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_second_ctrl_c_aborts_and_keeps_the_previous_snapshot(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-c", SLOW_FINAL_SNAPSHOT, "train", *TINY_ARGS, "--run-dir", str(run)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _wait_for_snapshot(proc, run)
    before = (run / "snapshot.pt").read_bytes()
    os.kill(proc.pid, signal.SIGINT)
    lines = []
    while not any("Ctrl-C again" in ln for ln in lines):  # the first one was taken
        lines.append(proc.stderr.readline())
        assert lines[-1], "".join(lines)
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert "aborted at once" in last and "previous snapshot is kept" in last and last.endswith("--resume")
    # the snapshot is the one before the stop: untouched, and it loads
    assert (run / "snapshot.pt").read_bytes() == before
    assert load_snapshot(run / "snapshot.pt")["env_step"] > 0


@pytest.mark.slow
def test_time_limit_of_seconds_exits_75_and_resumes_exactly(tmp_path):
    """A real `cody train` with a time limit of a few seconds stops with exit 75; the printed
    command continues it, and the two parts equal one uninterrupted run."""
    run = tmp_path / "parts"
    part = _cody(run, "--time-limit", "15s")
    _, err = part.communicate(timeout=600)
    assert part.returncode == EX_TEMPFAIL, err
    reached = load_snapshot(run / "snapshot.pt")["env_step"]
    assert 0 <= reached < 100_000
    cont = err.strip().splitlines()[-1].split("continue with: ", 1)[1].split()
    assert cont[:2] == ["cody", "train"] and cont[-3:] == ["--time-limit", "15s", "--resume"]
    # continued to a few evaluations past the stop (--steps may change on a resume), and compared
    # with one run of as many steps
    steps = ["--steps", str((reached // 160 + 2) * 160)]
    rest = _cody(run, *steps, "--resume")
    _, err = rest.communicate(timeout=600)
    assert rest.returncode == 0, err
    whole = _cody(tmp_path / "whole", *steps)
    _, err = whole.communicate(timeout=600)
    assert whole.returncode == 0, err
    for name in ("eval.csv", "train.csv"):
        assert rows(run / name) == rows(tmp_path / "whole" / name), name


# --- cody transfer ------------------------------------------------------------------------------
TRANSFER_TINY = ["--episode-length", "80", "--init-steps", "40", "--eval-every", "160", "--eval-episodes", "1",
                 "--batch-size", "8", "--replay-capacity", "1000", "--hidden-dim", "32", "--video-every", "0",
                 "--no-tensorboard", "--no-progress"]


def test_transfer_stops_on_its_time_limit_and_the_printed_command_continues(smoke_run, tmp_path, capsys):
    """`cody transfer --time-limit`: the frozen arm stops with a snapshot, exit 75 and the command;
    that command (here to a few steps past the stop) finishes the arm and the baseline."""
    from cody_cli.main import run

    out = tmp_path / "t"
    args = ["transfer", "--src", "cartpole-swingup", "--dst", "cartpole-balance", "--ckpt", str(smoke_run),
            "--steps", "100000", "--run-dir", str(out), *TRANSFER_TINY, "--time-limit", "20s"]
    assert run(args) == EX_TEMPFAIL
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "seed1/transfer: stopped at env step" in line and "(time limit 20s)" in line
    cont = line.split("continue with: ", 1)[1]
    assert cont.startswith("cody transfer ") and cont.endswith("--time-limit 20s --resume")
    reached = load_snapshot(out / "seed1" / "transfer" / "snapshot.pt")["env_step"]
    assert not (out / "seed1" / "baseline").exists()
    steps = str((reached // 160 + 1) * 160)
    assert run([*cont.split()[1:-3], "--steps", steps, "--resume"]) == 0
    for arm in ("transfer", "baseline"):
        assert load_snapshot(out / "seed1" / arm / "snapshot.pt")["env_step"] == int(steps)
