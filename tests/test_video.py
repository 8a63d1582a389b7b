"""`cody video` and training's evaluation videos: frame counts, sizes, the renderer, errors."""

from __future__ import annotations

import importlib
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import imageio
import numpy as np
import pytest
import torch
from PIL import Image
from typer.testing import CliRunner

from cody_cli import main as cli_main
from cody_tools import UsageError, train
from cody_tools.config import config_from_dict
from cody_tools.envs import DMCEnv, make_env
from cody_tools.episodes import reference_act, run_episode
from cody_tools.train import VIDEO_FPS, VIDEO_SIZE, Trainer, resume_config
from cody_tools.media import record_episode
from helpers import one_line_error, tiny_config

train_mod = importlib.import_module("cody_tools.train")  # the package's `train` is the function
runner = CliRunner()
# tiny_config: episodes of 80 env steps at action repeat 8; a video holds the frame after the
# reset and one after each agent step
FRAMES = 1 + 80 // 8


def invoke(*args: str):
    return runner.invoke(cli_main.app, ["video", *map(str, args)])


def mp4_frames(path: Path) -> np.ndarray:
    with imageio.get_reader(path) as reader:
        return np.stack([np.asarray(f) for f in reader])


def copy_run(run: Path, dst: Path, names=("config.json", "encoder.pt", "policy.pt")) -> Path:
    """The few files `cody video` reads, so the session's run folder stays as it is."""
    dst.mkdir(parents=True)
    for name in names:
        shutil.copy(run / name, dst / name)
    return dst


def detail(img: np.ndarray) -> float:
    """Mean absolute difference between neighbouring pixels: fine structure, which upscaling blurs."""
    img = img.astype(np.float64)
    return float(np.abs(np.diff(img, axis=0)).mean() + np.abs(np.diff(img, axis=1)).mean())


# cody video -------------------------------------------------------------------------------------
def test_run_folder_to_mp4_has_one_frame_per_step_at_the_size(smoke_run, tmp_path):
    run = copy_run(smoke_run, tmp_path / "run")
    result = invoke(run, "--episodes", "2", "--size", "64")
    assert result.exit_code == 0, result.output
    out = run / "videos" / "agent.mp4"
    assert f"video: {out}" in result.output
    frames = mp4_frames(out)
    assert frames.shape == (2 * FRAMES, 64, 64, 3)
    assert frames.std() > 5  # a picture, not a blank


def test_gif_with_its_frame_rate(smoke_run, tmp_path):
    out = tmp_path / "clip.gif"
    result = invoke(smoke_run / "policy.pt", "--out", out, "--size", "48", "--fps", "10")
    assert result.exit_code == 0, result.output
    with Image.open(out) as gif:
        assert gif.n_frames == FRAMES and gif.size == (48, 48)
        assert gif.info["duration"] == 100


def test_frames_are_rendered_at_the_size_not_the_observation_upscaled(smoke_run, tmp_path, monkeypatch):
    sizes = []
    real = DMCEnv.render
    monkeypatch.setattr(DMCEnv, "render", lambda self, size: sizes.append(size) or real(self, size))
    assert invoke(smoke_run, "--size", "96", "--out", tmp_path / "v.mp4").exit_code == 0
    assert sizes == [96] * FRAMES

    cfg = json.loads((smoke_run / "config.json").read_text())
    kw = dict(seed=0, episode_length=cfg["episode_length"], action_repeat=cfg["action_repeat"])
    frames, zeros = [], lambda obs: np.zeros(1, dtype=np.float32)
    with make_env(cfg["task"], **kw) as env:
        record_episode(env, zeros, 256, frames.append)
    with make_env(cfg["task"], **kw) as env:
        first = env.reset()
        direct = env.render(256)
    below_text = slice(64, None)  # the return is drawn in the top-left corner
    assert frames[0].shape == (256, 256, 3)
    np.testing.assert_array_equal(frames[0][below_text], direct[below_text])
    obs = first.frame.transpose(1, 2, 0)  # the 84x84 observation's newest frame
    upscaled = np.asarray(Image.fromarray(obs).resize((256, 256), Image.Resampling.BICUBIC))
    assert np.abs(frames[0][below_text].astype(int) - upscaled[below_text]).mean() > 1.0
    assert detail(frames[0][below_text]) > 1.5 * detail(upscaled[below_text])


def _differs(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels where two frames differ by more than coding noise (60 of 255)."""
    return float((np.abs(a.astype(int) - b.astype(int)).max(axis=-1) > 60).mean())


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_each_written_frame_is_its_own_render_never_composited_over_the_last(smoke_run, tmp_path, suffix):
    # README's strip once showed two poles on one cart: a video frame drawn over the previous
    # one would do that. Decode what cody video wrote and compare with the raw renders.
    out = tmp_path / f"random{suffix}"
    assert invoke(smoke_run, "--policy", "random", "--size", "64", "--seed", "3", "--out", out).exit_code == 0
    cfg = json.loads((smoke_run / "config.json").read_text())
    raw: list[np.ndarray] = []
    with make_env(cfg["task"], seed=3, episode_length=cfg["episode_length"],
                  action_repeat=cfg["action_repeat"]) as env:
        act = reference_act("random", env.action_low, env.action_high, 3)
        record_episode(env, act, 64, raw.append)
    decoded = np.stack([np.asarray(f)[..., :3] for f in imageio.mimread(out)]) if suffix == ".gif" \
        else mp4_frames(out)
    assert len(decoded) == len(raw) == FRAMES
    moved = 0
    for i in range(1, FRAMES):
        assert _differs(decoded[i], raw[i]) < 0.01, i       # the frame is its render, up to coding noise
        if _differs(raw[i], raw[i - 1]) > 0.02:             # where the scene moved, it is not the last one
            moved += 1
            assert _differs(decoded[i], raw[i - 1]) > 0.5 * _differs(raw[i], raw[i - 1]), i
    assert moved >= 3   # random actions move the cart and pole: the check above had frames to test


def test_recorded_episode_is_the_evaluation_episode(smoke_run):
    cfg = json.loads((smoke_run / "config.json").read_text())
    kw = dict(seed=5, episode_length=cfg["episode_length"], action_repeat=cfg["action_repeat"])
    act = lambda obs: np.full(1, 0.7, dtype=np.float32)  # noqa: E731
    with make_env(cfg["task"], **kw) as env:
        plain = run_episode(env, act)
    frames: list[np.ndarray] = []
    with make_env(cfg["task"], **kw) as env:
        recorded = record_episode(env, act, 32, frames.append)
    assert recorded == plain and len(frames) == FRAMES


def test_state_sac_policy_acts_on_the_state_and_is_still_rendered(state_run, tmp_path):
    out = tmp_path / "state.mp4"
    result = invoke(state_run, "--out", out, "--size", "64")
    assert result.exit_code == 0, result.output
    frames = mp4_frames(out)
    assert frames.shape == (FRAMES, 64, 64, 3) and frames.std() > 5


def test_encoder_without_policy_needs_random_and_random_writes_random_mp4(smoke_run, tmp_path):
    run = copy_run(smoke_run, tmp_path / "run", names=("config.json", "encoder.pt"))
    one_line_error(invoke(run), "no policy.pt", "--policy random")
    one_line_error(invoke(run / "encoder.pt"), "no policy.pt", "--policy random")
    result = invoke(run / "encoder.pt", "--policy", "random", "--size", "32")
    assert result.exit_code == 0, result.output
    assert mp4_frames(run / "videos" / "random.mp4").shape == (FRAMES, 32, 32, 3)


@pytest.mark.parametrize("args, needles", [
    (["--size", "100"], ["size", "multiple of 16", "from 16 to 1024", "100"]),
    (["--size", "0"], ["size", "multiple of 16", "0"]),
    (["--size", "2048"], ["from 16 to 1024", "2048"]),
    (["--fps", "0"], ["--fps must be from 1 to 240", "0"]),
    (["--episodes", "0"], ["--episodes must be from 1 to 1000", "0"]),
    (["--out", "clip.avi"], ["clip.avi", ".mp4 or .gif"]),
    (["--policy", "greedy"], ["'greedy'", "own, random"]),
])
def test_bad_options_are_one_line_errors(smoke_run, args, needles):
    one_line_error(invoke(smoke_run, *args), *needles)


def test_bad_checkpoints_are_one_line_errors(smoke_run, tmp_path):
    one_line_error(invoke(tmp_path / "nope"), str(tmp_path / "nope"), "no such file or folder")
    (tmp_path / "empty").mkdir()
    one_line_error(invoke(tmp_path / "empty"), "not a run folder", "policy.pt", "encoder.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint" * 10)
    one_line_error(invoke(junk), str(junk), "not a cody_tools checkpoint")
    one_line_error(invoke(smoke_run / "snapshot.pt"), "cody_tools.snapshot", "policy.pt")


# training ---------------------------------------------------------------------------------------
def eval_returns(run: Path) -> list[str]:
    return [line.split(",")[1] for line in (run / "eval.csv").read_text().splitlines()[1:]]


def test_training_records_the_last_evaluation_by_default_and_none_with_0(tmp_path, monkeypatch):
    logged = []
    monkeypatch.setattr(train_mod, "tensorboard_can_show_videos", lambda: True)
    monkeypatch.setattr("torch.utils.tensorboard.SummaryWriter.add_video",
                        lambda self, tag, video, step, fps: logged.append((tag, video.shape, video.dtype, step, fps)))
    with_video = train(tiny_config(steps=160, video_every=-1, tensorboard=True), tmp_path / "a").run_dir
    assert sorted(p.name for p in (with_video / "videos").iterdir()) == ["eval_160.mp4"]
    assert mp4_frames(with_video / "videos" / "eval_160.mp4").shape == (FRAMES, VIDEO_SIZE, VIDEO_SIZE, 3)
    assert logged == [("eval/video", (1, FRAMES, 3, VIDEO_SIZE, VIDEO_SIZE), torch.uint8, 160, VIDEO_FPS)]

    without = train(tiny_config(steps=160, video_every=0), tmp_path / "b").run_dir
    assert not (without / "videos").exists()
    # recording plays the evaluation's first episode itself: the returns do not change
    assert eval_returns(with_video) == eval_returns(without)


def test_which_evaluations_are_recorded():
    def due(every: int, step: int, steps: int = 1000, eval_every: int = 100) -> bool:
        cfg = SimpleNamespace(video_every=every, steps=steps, eval_every=eval_every)
        return Trainer._video_due(SimpleNamespace(cfg=cfg, env_step=step, next_eval=step))

    assert [s for s in range(0, 1001, 100) if due(3, s)] == [0, 300, 600, 900, 1000]
    assert [s for s in range(0, 1001, 100) if due(1, s)] == list(range(0, 1001, 100))
    assert [s for s in range(0, 1001, 100) if due(-1, s)] == [1000]
    assert not any(due(0, s) for s in range(0, 1001, 100))


def test_video_every_below_minus_one_is_refused(tmp_path):
    with pytest.raises(UsageError, match="--video-every must be at least -1, got -2"):
        train(tiny_config(video_every=-2), tmp_path / "r")


def test_old_config_without_video_every_resumes_and_records_once(tmp_path, capsys, monkeypatch):
    run = train(tiny_config(steps=160), tmp_path / "r").run_dir
    data = json.loads((run / "config.json").read_text())
    del data["video_every"]
    (run / "config.json").write_text(json.dumps(data))
    assert config_from_dict(data).video_every == -1
    monkeypatch.setattr(train_mod, "tensorboard_can_show_videos", lambda: False)
    capsys.readouterr()
    cfg = resume_config(run, {"steps": 240, "tensorboard": True})
    assert cfg.video_every == -1
    train(cfg, run, resume=True)
    assert sorted(p.name for p in (run / "videos").iterdir()) == ["eval_240.mp4"]
    notes = [ln for ln in capsys.readouterr().err.splitlines() if "moviepy" in ln]
    assert len(notes) == 1 and "videos only" in notes[0]
    # video_every is one of the fields a resume may change
    assert resume_config(run, {"video_every": 0}).video_every == 0
