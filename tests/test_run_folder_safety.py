"""A run folder is safe to stop, move and continue (#38): a failed start leaves nothing that blocks
the same command, a sweep never deletes results, ``transfer --force`` replaces its seed folder, a
moved folder finds its source encoder, and a group of checkpoint files stopped between its renames
is completed on resume."""

from __future__ import annotations

import errno
import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from cody_tools import runs, train
from cody_tools.checkpoints import load_snapshot
from cody_tools.errors import CheckpointError, RunLockedError, UsageError
from cody_tools.fileio import atomic_write_text, recover_files
from cody_tools.sweep import SweepConfig, run_sweep, summarize, train_one
from cody_tools.train import resume_config
from helpers import TINY_NETS, Interrupt, interrupt_at, tiny_config

pytestmark = pytest.mark.usefixtures("one_thread")
ROOT = Path(__file__).resolve().parent.parent
GROUP = (runs.ENCODER, runs.POLICY, runs.SNAPSHOT)


def step_of(path: Path) -> int:
    return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["env_step"])


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# writes: synced, and a group stopped between renames is completed --------------------------------
def _save_group(folder: Path, value: int) -> None:
    from cody_tools.checkpoints import save_files

    save_files([(folder / n, {"format": "x", "env_step": value, "t": torch.full((100,), value)}) for n in GROUP])


def test_a_group_stopped_after_its_first_rename_is_completed_by_recovery(tmp_path, monkeypatch):
    _save_group(tmp_path, 1)
    real, renamed = os.replace, []

    def stop_after_first(src, dst):
        if Path(dst).name in GROUP:
            if renamed:
                raise OSError(errno.EIO, "stopped between renames")
            renamed.append(dst)
        real(src, dst)

    monkeypatch.setattr(os, "replace", stop_after_first)
    with pytest.raises(OSError):
        _save_group(tmp_path, 2)
    monkeypatch.setattr(os, "replace", real)
    assert [step_of(tmp_path / n) for n in GROUP] == [2, 1, 1]  # encoder.pt newer than snapshot.pt
    notes = recover_files(tmp_path)
    assert len(notes) == 1 and "policy.pt" in notes[0] and "snapshot.pt" in notes[0], notes
    assert [step_of(tmp_path / n) for n in GROUP] == [2, 2, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(GROUP)  # no journal, no temporary
    assert recover_files(tmp_path) == []


KILLED = ("import os, signal, sys, torch\nfrom pathlib import Path\nfrom cody_tools.checkpoints import save_files\n"
          "where, at = sys.argv[1], sys.argv[2]\nreal, calls = os.replace, []\n"
          "def replace(src, dst):\n"
          "    if at == 'rename' and Path(dst).name == 'policy.pt':\n"
          "        os.kill(os.getpid(), signal.SIGKILL)\n"
          "    real(src, dst)\n"
          "os.replace = replace\n"
          "class Bomb:\n"
          "    def __reduce_ex__(self, proto):\n"
          "        os.kill(os.getpid(), signal.SIGKILL)\n"
          "def payload(name):\n"
          "    data = {'format': 'x', 'env_step': 2, 't': torch.full((100,), 2)}\n"
          "    return {**data, 'bomb': Bomb()} if at == 'write' and name == 'snapshot.pt' else data\n"
          "save_files([(Path(where) / n, payload(n)) for n in ('encoder.pt', 'policy.pt', 'snapshot.pt')])\n")


@pytest.mark.parametrize("at, after", [("rename", 2), ("write", 1)])
def test_a_process_killed_in_a_group_write_leaves_one_whole_set_after_recovery(tmp_path, at, after):
    _save_group(tmp_path, 1)
    out = subprocess.run([sys.executable, "-c", KILLED, str(tmp_path), at], cwd=ROOT, capture_output=True,
                         timeout=120)
    assert out.returncode == -9, out.stderr
    left = sorted(p.name for p in tmp_path.iterdir())
    assert any(n.endswith(".tmp") for n in left), left  # the kill left its temporaries
    recover_files(tmp_path)
    assert [step_of(tmp_path / n) for n in GROUP] == [after] * 3
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(GROUP)


def test_atomic_write_syncs_the_file_and_its_folder(tmp_path, monkeypatch):
    synced, real = [], os.fsync

    def spy(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(os, "fsync", spy)
    atomic_write_text(tmp_path / "a.json", "{}")
    assert any(Path(p).name.startswith(".a.json.") for p in synced), synced  # the temporary, before its rename
    assert synced[-1] == str(tmp_path)  # the folder, after it


@pytest.mark.slow
def test_a_resume_after_a_stop_between_renames_continues_from_the_newest_whole_set(tmp_path, monkeypatch):
    run = tmp_path / "run"
    cfg = tiny_config("pixel-sac", steps=160, tensorboard=False)
    train(cfg, run)
    real = os.replace

    def stop_at_policy(src, dst):
        if Path(dst) == run / runs.POLICY:
            raise OSError(errno.EIO, "stopped between renames")
        real(src, dst)

    monkeypatch.setattr(os, "replace", stop_at_policy)
    with pytest.raises(OSError):
        train(tiny_config("pixel-sac", steps=320, tensorboard=False), run, resume=True)
    monkeypatch.setattr(os, "replace", real)
    assert [step_of(run / n) for n in GROUP] == [320, 160, 160]
    steps: list[int] = []  # agent steps the resume takes: none, its snapshot is the one at 320
    result = train(tiny_config("pixel-sac", steps=320, tensorboard=False), run, resume=True, callback=steps.append)
    assert steps == [] and result.env_step == 320 and [step_of(run / n) for n in GROUP] == [320, 320, 320]
    assert int(load_snapshot(run / runs.SNAPSHOT)["env_step"]) == 320
    assert [r["step"] for r in runs.read_eval(run)] == [0, 160, 320]


# a failed start ---------------------------------------------------------------------------------
@pytest.fixture
def closed_envs(monkeypatch):
    """Every environment the trainer makes, and which of them were closed."""
    train_module = importlib.import_module("cody_tools.train")  # the package's `train` is the function
    made, closed = [], []
    real_make = train_module.make_env

    def make(*args, **kw):
        env = real_make(*args, **kw)
        real_close = env.close
        env.close = lambda: (closed.append(env), real_close())
        made.append(env)
        return env

    monkeypatch.setattr(train_module, "make_env", make)
    return made, closed


def test_a_damaged_encoder_init_leaves_nothing_and_closes_its_environments(smoke_run, tmp_path, closed_envs):
    bad = tmp_path / "bad" / "encoder.pt"
    bad.parent.mkdir()
    bad.write_bytes((smoke_run / runs.ENCODER).read_bytes()[:5000])
    run = tmp_path / "run"
    for _ in range(2):  # the same command fails the same way: no "already exists"
        with pytest.raises(CheckpointError, match="truncated"):
            train(tiny_config("pixel-sac", encoder_init=str(bad), freeze_encoder=True), run)
        assert not run.exists()
    made, closed = closed_envs
    assert len(made) == 4 and all(any(e is c for c in closed) for e in made)


def test_an_architecture_mismatch_in_a_sweep_leaves_only_its_log(smoke_run, tmp_path, closed_envs):
    run = tmp_path / "run"
    cfg = tiny_config("pixel-sac", encoder_init=str(smoke_run / runs.ENCODER), **{**TINY_NETS, "num_filters": 4})
    for _ in range(2):  # run again, the sweep's task starts it anew: nothing blocks it
        out = train_one(cfg.to_dict(), str(run))
        assert out["state"] == "failed" and "does not fit" in out["error"], out
        assert sorted(p.name for p in run.iterdir()) == ["sweep.log"]
    assert (run / "sweep.log").read_text().count("Traceback") == 1  # the new attempt replaced the old log
    made, closed = closed_envs
    assert len(made) == 4 and all(any(e is c for c in closed) for e in made)


def test_a_start_without_egl_leaves_no_folder_and_the_same_command_fails_alike(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "MUJOCO_GL": "egl", "__EGL_VENDOR_LIBRARY_FILENAMES": str(tmp_path / "none.json"),
           "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "cli.main", "train", "--task", "cartpole-swingup", "--method", "pixel-sac",
           "--preset", "smoke", "--steps", "160", "--run-dir", str(run), "--no-progress"]
    outs = [subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300) for _ in range(2)]
    for out in outs:
        assert out.returncode != 0 and "already exists" not in out.stderr, out.stderr[-2000:]
    assert not run.exists()


def test_a_run_interrupted_after_its_first_snapshot_keeps_its_folder(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(Interrupt):
        train(tiny_config("pixel-sac", steps=320, tensorboard=False), run, callback=interrupt_at(80))
    assert (run / runs.SNAPSHOT).is_file() and (run / runs.CONFIG).is_file()


# a sweep never deletes results -----------------------------------------------------------------
TINY = dict(episode_length=80, init_steps=40, eval_every=160, eval_episodes=1, batch_size=8,
            replay_capacity=1000, tensorboard=False, video_every=0, **TINY_NETS)


def test_a_sweep_skips_and_reports_results_without_a_snapshot(smoke_run, tmp_path):
    root = tmp_path / "sweep"
    run = runs.run_dir("cartpole-swingup", "cody", 3, root)
    shutil.copytree(smoke_run, run)
    (run / runs.SNAPSHOT).unlink()  # removed to save disk
    before = tree(run)
    cfg = SweepConfig(tasks=["cartpole-swingup"], methods=["cody"], seeds=[3], steps=320, root=str(root),
                      overrides=TINY)
    _, specs = run_sweep(cfg)  # every run skipped: Ray never starts
    assert [s.state for s in specs] == ["skipped"]
    text = summarize(specs)
    assert f"skipped: {run}: kept: results to env step 160 and no snapshot.pt" in text, text
    assert tree(run) == before
    # the run's own task, if it is reached, refuses the folder rather than replacing it
    out = train_one(tiny_config("cody", steps=320, **TINY).to_dict(), str(run))
    assert out["state"] == "failed" and "already exists" in out["error"], out
    assert {k: v for k, v in tree(run).items() if k != "sweep.log"} == before


def test_run_status_names_kept_results():
    assert runs.status(ROOT / "docs" / "results" / "transfer-cartpole" / "scratch-cody" / "seed1",
                       10 ** 9).state == "kept"


TRANSFER_TINY = dict(episode_length=80, init_steps=40, eval_every=80, eval_episodes=1, batch_size=8,
                     replay_capacity=1000, hidden_dim=32, tensorboard=False)


# transfer --force replaces its seed folder -----------------------------------------------------
def test_force_empties_the_seed_folder_and_refuses_an_arm_being_written(tmp_path):
    seed = tmp_path / "t" / "seed1"
    for arm in ("transfer", "baseline"):
        (seed / arm).mkdir(parents=True)
        (seed / arm / runs.EVAL_CSV).write_text("step,return_mean,return_std\n0,1,0\n")
    (seed / runs.TRANSFER_INFO).write_text("{}")
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom cody_tools import runs\n"
                               "with runs.writer_lock(sys.argv[1]):\n    print('held', flush=True)\n"
                               "    time.sleep(60)\n", str(seed / "baseline")], cwd=ROOT, stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with runs.writer_lock(seed) as existed, pytest.raises(RunLockedError):
            runs.prepare_seed_folder(seed, False, True, existed)
        assert (seed / "transfer" / runs.EVAL_CSV).is_file() and (seed / runs.TRANSFER_INFO).is_file()
    finally:
        holder.kill()
        holder.wait()
    with runs.writer_lock(seed) as existed:
        runs.prepare_seed_folder(seed, False, True, existed)
        assert [p.name for p in seed.iterdir()] == [runs.WRITER_LOCK]


@pytest.mark.slow
def test_transfer_force_without_a_baseline_leaves_no_stale_baseline(smoke_run, tmp_path):
    from cody_tools.report import find_runs
    from cody_tools.transfer import TransferConfig, run_transfer

    def transfer(**kw):
        return run_transfer(TransferConfig(src="cartpole-swingup", dst="cartpole-balance",
                                           ckpt=str(smoke_run / runs.ENCODER), steps=80, run_dir=str(tmp_path / "t"),
                                           progress=False, overrides=TRANSFER_TINY, **kw))

    transfer()
    assert (tmp_path / "t" / "seed1" / "baseline" / runs.EVAL_CSV).is_file()
    result = transfer(force=True, baseline="none")
    assert not (tmp_path / "t" / "seed1" / "baseline").exists() and result.baseline_eval is None
    assert [runs.transfer_arm_of(r.path) for r in find_runs(tmp_path / "t")] == ["transfer"]


# a moved folder finds its source ---------------------------------------------------------------
SRC = "cartpole-swingup-cody-seed3"


@pytest.fixture
def moved_transfer(smoke_run, tmp_path):
    """A transfer arm interrupted after its first snapshot, then its tree (source included) moved."""
    old = tmp_path / "old"
    shutil.copytree(smoke_run, old / SRC)
    arm = old / "t" / "seed3" / "transfer"
    cfg = tiny_config("pixel-sac", task="cartpole-balance", steps=320, tensorboard=False,
                      encoder_init=str((old / SRC / runs.ENCODER).resolve()), freeze_encoder=True)
    with pytest.raises(Interrupt):
        train(cfg, arm, callback=interrupt_at(80))
    info = runs.source_info(arm)
    assert info["path"] == f"../../../{SRC}/encoder.pt" and info["absolute"] == cfg.encoder_init
    new = tmp_path / "new"
    old.rename(new)
    return new, cfg


def test_a_moved_run_folder_resumes_with_its_source_found_by_its_relative_path(moved_transfer):
    new, cfg = moved_transfer
    arm = new / "t" / "seed3" / "transfer"
    assert not Path(cfg.encoder_init).exists()
    result = train(resume_config(arm, {"steps": 160}), arm, resume=True)
    assert result.env_step == 160
    # the config keeps the path it started with; the source was found where it is now
    assert runs.read_json(arm)["encoder_init"] == cfg.encoder_init
    # a resume given the source's new path (cody transfer --resume from the new place) agrees too
    moved = {**cfg.to_dict(), "steps": 240, "encoder_init": str(new / SRC / runs.ENCODER)}
    from cody_tools.config import config_from_dict

    assert train(config_from_dict(moved), arm, resume=True).env_step == 240


def test_a_source_that_changed_since_is_one_line(moved_transfer):
    new, _ = moved_transfer
    arm = new / "t" / "seed3" / "transfer"
    with (new / SRC / runs.ENCODER).open("ab") as f:
        f.write(b"\0")  # not the file the run started from
    with pytest.raises(CheckpointError) as err:
        train(resume_config(arm, {"steps": 160}), arm, resume=True)
    assert "changed since the run started" in str(err.value) and "\n" not in str(err.value)


def test_an_old_folder_without_source_json_resumes_in_place(smoke_run, tmp_path):
    arm = tmp_path / "arm"
    cfg = tiny_config("pixel-sac", task="cartpole-balance", steps=320, tensorboard=False,
                      encoder_init=str(smoke_run / runs.ENCODER), freeze_encoder=True)
    with pytest.raises(Interrupt):
        train(cfg, arm, callback=interrupt_at(80))
    (arm / runs.SOURCE_INFO).unlink()
    assert train(resume_config(arm, {"steps": 160}), arm, resume=True).env_step == 160


def test_a_moved_policy_on_an_external_encoder_still_loads(tmp_path):
    from cody_tools.encoders import load_policy
    from cody_tools.external import export_encoder
    from tiny_external import TINY_META, Tiny

    torch.manual_seed(0)
    old = tmp_path / "old"
    side = export_encoder(Tiny(), torch.rand(2, 3, 16, 16), TINY_META, old / "enc" / "tiny.pt", format="torchscript")
    run = old / "run"
    train(tiny_config("pixel-sac", task="cartpole-balance", steps=80, eval_every=80, tensorboard=False,
                      encoder_init=str(side), freeze_encoder=True, frame_stack=1, image_size=16, latent_dim=4), run)
    assert load_policy(run / runs.POLICY).meta["arch"]["sidecar"] == str(side.resolve())
    new = tmp_path / "new"
    old.rename(new)
    policy = load_policy(new / "run" / runs.POLICY)
    assert policy.act(torch.zeros(3, 16, 16, dtype=torch.uint8).numpy()).shape == (1,)


def test_report_reads_a_moved_source_by_its_recorded_path_and_never_by_name(moved_transfer, tmp_path, monkeypatch):
    from cody_tools.report import source_text

    new, cfg = moved_transfer
    arm = new / "t" / "seed3" / "transfer"
    saved = runs.read_json(arm)
    assert source_text(saved, arm) == "160 env steps of cartpole-swingup (cody, float32), frozen"
    # without source.json (an older folder) a folder of the same name elsewhere is not guessed
    (arm / runs.SOURCE_INFO).unlink()
    monkeypatch.chdir(tmp_path)
    shutil.copytree(new / SRC, tmp_path / runs.ROOT / SRC)
    assert source_text(saved, arm) == "cartpole-swingup (cody) (env steps unknown), frozen"
