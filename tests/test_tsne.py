"""`cody tsne` end to end on a smoke checkpoint, and the shared rollout collection."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.analysis import TsneConfig, collect, run_tsne
from cody_tools.analysis.rollouts import cache_path
from cody_tools.analysis.tsne import parse_grid, sample_evenly
from cody_tools.checkpoints import load_encoder
from cody_tools.errors import UsageError
from helpers import CODY_TOL, one_line_error

runner = CliRunner()
SMALL = dict(episodes=4, points=30, grid="6x6", perplexity=5.0, cell_px=10, show_progress=False)


def test_rollouts_have_aligned_fields_and_true_latents(smoke_run):
    ro = collect(smoke_run, episodes=2, seed=5, use_cache=False, show_progress=False)
    n = len(ro)
    assert n == 20  # 2 episodes of 80 env steps at action repeat 8
    assert ro.frames.shape == (n, 3, 84, 84) and ro.frames.dtype == np.uint8
    assert ro.latents.shape == (n, 16) and ro.actions.shape == (n, 1)
    assert ro.qpos.shape == (n, 2) and ro.qvel.shape == (n, 2)
    assert list(ro.steps[:10]) == list(range(10)) and set(ro.episodes) == {0, 1}
    assert np.all(np.abs(ro.actions) <= 1)
    # the stored frame is the newest frame of the observation the latent was computed from:
    # at an episode start the stack is 3 copies of the first frame, so its latent is reproducible
    enc = load_encoder(smoke_run / "encoder.pt")
    first = np.concatenate([ro.frames[0]] * 3)[None]
    np.testing.assert_allclose(enc.encode(first)[0], ro.latents[0], rtol=CODY_TOL, atol=CODY_TOL)  # batch of 1 vs many


def test_rollouts_are_cached_and_deterministic(smoke_run):
    a = collect(smoke_run, episodes=2, seed=9, policy="random", show_progress=False)
    path = cache_path(smoke_run / "encoder.pt", None, 2, 9)
    assert path.is_file()
    b = collect(smoke_run, episodes=2, seed=9, policy="random", use_cache=False, show_progress=False)
    for name in ["latents", "actions", "rewards", "qpos", "frames"]:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    trained = collect(smoke_run, episodes=2, seed=9, policy="trained", use_cache=False, show_progress=False)
    assert not np.array_equal(trained.actions, a.actions)


def test_trained_policy_needs_policy_file(smoke_run, tmp_path):
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(smoke_run / "encoder.pt", lone / "encoder.pt")
    with pytest.raises(UsageError, match="policy.pt"):
        collect(lone, episodes=1, policy="trained")


def test_tsne_writes_consistent_files(smoke_run, tmp_path):
    out = tmp_path / "out"
    res = run_tsne(TsneConfig(checkpoint=str(smoke_run / "encoder.pt"), out=str(out), **SMALL))
    assert res.points == 30 and (res.rows, res.cols) == (6, 6)
    with Image.open(res.grid_png) as im:
        assert im.size == (6 * 10, 6 * 10)
    with Image.open(res.scatter_png) as im:
        assert im.size == (800, 700)
    data = np.load(res.npz)
    ro = collect(smoke_run, episodes=4, seed=0, show_progress=False)
    idx = data["frame_index"]
    assert len(idx) == 30 and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(data["latents"], ro.latents[idx])
    np.testing.assert_array_equal(data["rewards"], ro.rewards[idx])
    np.testing.assert_array_equal(data["episodes"], ro.episodes[idx])
    cells = data["cells"]
    assert cells.shape == (30, 2) and len({tuple(c) for c in cells}) == 30
    assert cells.min() >= 0 and cells[:, 0].max() < 6 and cells[:, 1].max() < 6
    assert data["coords"].shape == (30, 2)
    # the frame drawn in a cell is the frame of the point snapped there
    grid = np.asarray(Image.open(res.grid_png))
    r, c = cells[0]
    cell = grid[(5 - r) * 10:(6 - r) * 10, c * 10:(c + 1) * 10]
    thumb = np.asarray(Image.fromarray(ro.frames[idx[0]].transpose(1, 2, 0)).resize((10, 10), Image.Resampling.BILINEAR))
    np.testing.assert_array_equal(cell, thumb)


def test_tsne_same_seed_same_npz(smoke_run, tmp_path):
    cfg = dict(checkpoint=str(smoke_run), **SMALL)
    a = np.load(run_tsne(TsneConfig(out=str(tmp_path / "a"), **cfg)).npz)
    b = np.load(run_tsne(TsneConfig(out=str(tmp_path / "b"), **cfg)).npz)
    assert sorted(a.files) == sorted(b.files)
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key])


def test_sample_evenly_and_grid_parsing():
    assert list(sample_evenly(10, 3)) == [0, 4, 9] or list(sample_evenly(10, 3)) == [0, 5, 9]
    assert list(sample_evenly(4, 10)) == [0, 1, 2, 3]
    assert parse_grid("30x20") == (30, 20) and parse_grid("5X4") == (5, 4)
    for bad in ["30", "30x", "x20", "0x5", "3x-2", "axb"]:
        with pytest.raises(UsageError, match="RxC"):
            parse_grid(bad)


def test_cli_tsne_runs_and_prints_paths(smoke_run, tmp_path):
    out = tmp_path / "cli"
    result = runner.invoke(app, ["tsne", str(smoke_run / "encoder.pt"), "--episodes", "4", "--points", "30",
                                 "--grid", "6x6", "--perplexity", "5", "--cell-px", "10", "--out", str(out),
                                 "--color", "qvel"])
    assert result.exit_code == 0, result.output
    for name in ["tsne_grid.png", "tsne_scatter.png", "tsne.npz"]:
        assert str(out / name) in result.output and (out / name).is_file()


def test_cli_tsne_errors(smoke_run, state_run, tmp_path):
    ckpt = str(smoke_run / "encoder.pt")
    one_line_error(runner.invoke(app, ["tsne", ckpt, "--grid", "30by20"]), "30by20", "RxC")
    one_line_error(runner.invoke(app, ["tsne", ckpt, "--points", "600", "--grid", "20x15"]),
                   "600 points", "20x15", "300 cells")
    one_line_error(runner.invoke(app, ["tsne", str(state_run / "encoder.pt")]), "state-sac", "no pixel encoder")
    junk = tmp_path / "junk.pt"
    junk.write_text("not a checkpoint")
    one_line_error(runner.invoke(app, ["tsne", str(junk)]), str(junk))
    one_line_error(runner.invoke(app, ["tsne", str(tmp_path / "missing.pt")]), "missing.pt")
    one_line_error(runner.invoke(app, ["tsne", ckpt, "--color", "speed"]), "speed", "qvel")
