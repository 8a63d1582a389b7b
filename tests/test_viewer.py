"""`cody browse` without a browser: picking, the viewer state, projections, the viser wiring, CLI errors."""

from __future__ import annotations

import socket
import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cody_cli.main import app as cli_app
from helpers import one_line_error as cli_one_line_error
from helpers import CODY_TOL, save_edited
from cody_tools.analysis.rollouts import Rollouts, cache_path, collect, encode_rollouts
from cody_tools.checkpoints import load_encoder
from cody_tools.errors import UsageError
from cody_tools.viewer import BrowseConfig, CheckpointView, ViewerState, check_port, pick_nearest_to_ray
from cody_tools.analysis.coloring import COLORINGS
from cody_tools.viewer.colors import legend_html
from cody_tools.viewer.images import frame_image, thumbnail_grid
from cody_tools.viewer.loading import build_state
from cody_tools.viewer import state as state_module
from cody_tools.viewer.state import COMPARE_OFFSET, nearest_neighbours, neighbour_table, shared_counts
from cody_tools.viewer.projection import normalise, pca_3d, project

runner = CliRunner()


# helpers
def fake_rollouts(episodes: int = 3, length: int = 12, latent_dim: int = 6, seed: int = 0) -> Rollouts:
    """Random rollouts; episode e has steps 0..length-1, rows shuffled so that order is not assumed."""
    rng = np.random.default_rng(seed)
    n = episodes * length
    perm = rng.permutation(n)
    return Rollouts(
        frames=rng.integers(0, 256, (n, 3, 8, 8), dtype=np.uint8),
        latents=rng.normal(size=(n, latent_dim)).astype(np.float32),
        actions=rng.uniform(-1, 1, (n, 2)).astype(np.float32),
        rewards=rng.uniform(0, 1, n).astype(np.float32),
        episodes=np.repeat(np.arange(episodes), length)[perm],
        steps=np.tile(np.arange(length), episodes)[perm],
        qpos=rng.normal(size=(n, 2)), qvel=rng.normal(size=(n, 3)))


def fake_state(k: int = 4, views: int = 2, compare: bool = False, policy: str = "", **kw) -> ViewerState:
    ro = fake_rollouts(**kw)
    rng = np.random.default_rng(1)
    vs = [CheckpointView("first", ro.latents, project(ro.latents, "pca"))]
    for i in range(1, views):
        lat = rng.normal(size=ro.latents.shape).astype(np.float32)
        vs.append(CheckpointView(f"other{i}", lat, project(lat, "pca", reference=vs[0].points)))
    return ViewerState(ro, vs, k=k, task="fake-task", projection="pca", compare=compare, policy=policy)


def one_line_error(result, *needles: str) -> str:
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


# picking
def pick_by_loop(points, origin, direction, max_dist):
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    best, best_key = None, None
    for i, p in enumerate(points):
        rel = np.asarray(p, float) - origin
        t = float(rel @ d)
        if t <= 0:
            continue
        perp = float(np.linalg.norm(rel - t * d))
        if perp <= max_dist and (best_key is None or (perp, t) < best_key):
            best, best_key = i, (perp, t)
    return best


def test_pick_matches_a_plain_loop():
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (200, 3))
    hits = misses = 0
    for _ in range(300):
        origin = rng.uniform(-3, 3, 3)
        target = points[rng.integers(200)] + rng.normal(scale=0.05, size=3)
        direction = (target - origin) * rng.uniform(0.1, 5)  # any length
        max_dist = float(rng.choice([0.001, 0.02, 0.1]))
        got = pick_nearest_to_ray(points, origin, direction, max_dist)
        assert got == pick_by_loop(points, origin, direction, max_dist)
        hits, misses = hits + (got is not None), misses + (got is None)
    assert hits > 50 and misses > 50  # both outcomes were exercised


def test_pick_ignores_points_behind_the_origin():
    points = np.array([[0.0, 0.0, -1.0],    # exactly on the ray's line, behind the origin
                       [0.05, 0.0, 2.0]])   # in front, a little off the ray
    assert pick_nearest_to_ray(points, (0, 0, 0), (0, 0, 1), 0.1) == 1
    assert pick_nearest_to_ray(points[:1], (0, 0, 0), (0, 0, 1), 0.1) is None


def test_pick_nothing_within_max_dist_is_none():
    points = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    assert pick_nearest_to_ray(points, (0, 0, 0), (0, 0, 1), 0.5) is None
    assert pick_nearest_to_ray(points, (0, 0, 0), (0, 0, 1), 1.0) == 0  # a full tie: the lower index
    assert pick_nearest_to_ray(np.zeros((0, 3)), (0, 0, 0), (0, 0, 1), 1.0) is None


def test_pick_prefers_closest_to_ray_then_nearest_along_it():
    points = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 2.0], [0.01, 0.0, 1.0]])
    assert pick_nearest_to_ray(points, (0, 0, 0), (0, 0, 1), 0.1) == 1
    with pytest.raises(ValueError, match="non-zero"):
        pick_nearest_to_ray(points, (0, 0, 0), (0, 0, 0), 0.1)


# state
def test_select_finds_the_true_k_nearest_in_latent_space():
    st = fake_state(k=5)
    for row in [0, 7, 20]:
        st.select(row)
        lat = st.view.latents.astype(np.float64)
        dists = sorted((float(np.sqrt(((lat[j] - lat[row]) ** 2).sum())), j) for j in range(len(lat)) if j != row)
        assert list(st.neighbours) == [j for _, j in dists[:5]]
        assert st.selected == row and st.episode == st.rollouts.episodes[row] and st.panel_visible
    st.clear()
    assert st.selected is None and len(st.neighbours) == 0 and not st.panel_visible and st.info() == {}


def test_neighbours_come_from_latents_not_the_projection():
    ro = fake_rollouts(latent_dim=10)
    points = np.zeros((len(ro), 3), np.float32)  # a projection that would make every step equal
    st = ViewerState(ro, [CheckpointView("only", ro.latents, points)], k=3)
    st.select(4)
    d = np.linalg.norm(ro.latents - ro.latents[4], axis=1)
    d[4] = np.inf
    assert set(st.neighbours) == set(np.argsort(d)[:3])


def test_colour_values_per_option():
    st = fake_state()
    ro = st.rollouts
    expected = {
        "reward": ro.rewards, "step": ro.steps, "episode": ro.episodes,
        "action": [np.sqrt(sum(a * a for a in row)) for row in ro.actions.astype(float)],
        "qvel": [np.sqrt(sum(v * v for v in row)) for row in ro.qvel],
    }
    assert set(expected) == set(COLORINGS)
    for name, values in expected.items():
        st.set_coloring(name)
        np.testing.assert_allclose(st.point_values(), np.asarray(values, float), rtol=1e-6)
        colors = st.colors()
        assert colors.shape == (len(ro), 3) and colors.dtype == np.uint8
    # the legend names the colouring and its range; episodes get one swatch each
    st.set_coloring("reward")
    html = legend_html(st.point_values(), "reward")
    assert f"{ro.rewards.min():.3g}" in html and f"{ro.rewards.max():.3g}" in html and "gradient" in html
    assert legend_html(ro.episodes, "episode").count("background:rgb") == 3
    # episodes are coloured apart; a constant value gets one colour
    st.set_coloring("episode")
    assert len({tuple(c) for c in st.colors()}) == 3
    with pytest.raises(UsageError, match="colouring 'speed'"):
        st.set_coloring("speed")


def test_scrub_stays_in_the_episode_and_clamps():
    st = fake_state(episodes=3, length=12)
    ro = st.rollouts
    row = int(np.flatnonzero((ro.episodes == 1) & (ro.steps == 5))[0])
    st.select(row)
    assert st.position == 5
    for pos, step in [(0, 0), (7, 7), (-3, 0), (99, 11)]:
        got = st.scrub(pos)
        assert st.selected == got and ro.episodes[got] == 1 and ro.steps[got] == step
    assert not st.advance()                       # at the last step: stays
    assert ro.steps[st.selected] == 11
    assert st.advance(-1) and ro.steps[st.selected] == 10
    st.scrub(0)
    assert not st.advance(-1) and ro.steps[st.selected] == 0
    np.testing.assert_array_equal(st.trajectory(), st.points[st.episode_rows(1)])
    assert list(ro.steps[st.episode_rows(1)]) == list(range(12))


def test_play_runs_to_the_end_and_restarts_there():
    st = fake_state(episodes=2, length=4)
    assert st.toggle_play() and st.playing
    assert st.rollouts.steps[st.selected] == 0 and st.rollouts.episodes[st.selected] == 0  # nothing selected: episode 0
    moves = 0
    while st.advance():
        moves += 1
    assert moves == 3 and st.rollouts.steps[st.selected] == 3
    assert not st.toggle_play()
    assert st.toggle_play() and st.rollouts.steps[st.selected] == 0  # at the end: starts again


def test_switching_checkpoint_keeps_the_selected_step():
    st = fake_state(k=3, views=3)
    st.select(9)
    before = st.neighbours.copy()
    st.set_checkpoint("other2")
    assert st.checkpoint == 2 and st.selected == 9 and st.view.name == "other2"
    lat = st.views[2].latents
    d = np.linalg.norm(lat - lat[9], axis=1)
    d[9] = np.inf
    assert list(st.neighbours) == list(np.argsort(d, kind="stable")[:3])
    assert not np.array_equal(before, st.neighbours)
    st.set_checkpoint(0)
    assert st.selected == 9 and list(st.neighbours) == list(before)
    with pytest.raises(UsageError, match="unknown checkpoint 'nope'"):
        st.set_checkpoint("nope")


def test_click_ray_through_a_point_selects_it_and_empty_space_keeps_selection():
    st = fake_state()
    target = st.points[11].astype(float)
    origin = np.array([3.0, -3.0, 2.0])
    assert st.pick(origin, target - origin) == 11 and st.selected == 11
    assert st.pick(origin, origin) is None          # pointing away from the cloud
    assert st.selected == 11
    assert 0 < st.point_size < st.pick_radius < 0.1 * st.extent


# compare mode
def test_neighbour_table_and_agreement_match_a_plain_loop(monkeypatch):
    rng = np.random.default_rng(5)
    a = rng.integers(0, 3, (30, 2)).astype(np.float32)   # few distinct values: many distance ties
    b = rng.normal(size=(30, 4)).astype(np.float32)
    monkeypatch.setattr(state_module, "CHUNK_VALUES", 16)  # several blocks of rows
    for lat in (a, b):
        table = neighbour_table(lat, 6)
        assert table.shape == (30, 6)
        for i in range(30):
            assert list(table[i]) == list(nearest_neighbours(lat, i, 6))
    assert neighbour_table(a, 50).shape == (30, 29)           # k above the other rows: all of them
    ro = fake_rollouts(episodes=2, length=15)
    st = ViewerState(ro, [CheckpointView("a", a, project(a, "pca")), CheckpointView("b", b, project(b, "pca"))],
                     k=6, compare=True)
    counts = []
    for i in range(30):
        shared = set(nearest_neighbours(a, i, 6)) & set(nearest_neighbours(b, i, 6))
        counts.append(len(shared))
        st.select(i)
        assert st.shared_count() == len(shared)
    assert st.agreement() == pytest.approx(np.mean(counts))
    assert list(shared_counts(neighbour_table(a, 6), neighbour_table(a, 6))) == [6] * 30
    same = ViewerState(ro, [CheckpointView("a", a, st.views[0].points), CheckpointView("a2", a, st.views[0].points)],
                       k=6, compare=True)
    assert same.agreement() == 6.0                            # one latent space agrees with itself fully
    assert fake_state().agreement() is None and fake_state().shared_count() is None


def test_compare_pick_in_the_second_cloud_selects_the_step_in_both():
    st = fake_state(k=4, compare=True)
    assert st.side_by_side and st.shown == [0, 1]
    np.testing.assert_allclose(st.offset(0), [-COMPARE_OFFSET, 0, 0])
    np.testing.assert_allclose(st.offset(1), [COMPARE_OFFSET, 0, 0])
    np.testing.assert_allclose(st.world_points(1), st.views[1].points + [COMPARE_OFFSET, 0, 0], atol=1e-6)
    assert st.world_points(0)[:, 0].max() < st.world_points(1)[:, 0].min()   # side by side, apart
    origin = np.array([0.5, -6.0, 2.0])
    target = st.world_points(1)[13].astype(float)
    assert st.pick(origin, target - origin) == 13 and st.selected == 13
    for v in (0, 1):
        assert list(st.neighbour_sets[v]) == list(nearest_neighbours(st.views[v].latents, 13, 4))
    assert not np.array_equal(st.neighbour_sets[0], st.neighbour_sets[1])
    assert list(st.neighbours) == list(st.neighbour_sets[0])
    shared = len(set(st.neighbour_sets[0]) & set(st.neighbour_sets[1]))
    assert st.shared_count() == shared and st.info()["shared"] == shared
    assert st.info()["checkpoint"] == "first and other1 side by side"
    target = st.world_points(0)[20].astype(float)         # and in the first cloud
    assert st.pick(origin, target - origin) == 20 and st.selected == 20
    # a ray through a cloud's own coordinates, between the clouds, hits nothing
    assert st.pick(np.array([0.0, -6.0, 0.0]), (0, 1, 0)) is None and st.selected == 20
    np.testing.assert_array_equal(st.trajectory(1), st.views[1].points[st.episode_rows()])


def test_compare_mode_switches_to_one_checkpoint_and_back():
    st = fake_state(k=3, compare=True)
    assert st.choices == ["first and other1 side by side", "first", "other1"]
    assert st.choice == st.choices[0]
    st.select(5)
    st.set_checkpoint("other1")                                # one at a time, as without compare
    assert not st.side_by_side and st.shown == [1] and st.choice == "other1" and st.selected == 5
    np.testing.assert_array_equal(st.offset(1), np.zeros(3))
    np.testing.assert_array_equal(st.world_points(1), st.views[1].points)
    assert list(st.neighbours) == list(nearest_neighbours(st.views[1].latents, 5, 3))
    target = st.views[1].points[8].astype(float)
    origin = np.array([3.0, -3.0, 2.0])
    assert st.pick(origin, target - origin) == 8
    st.set_checkpoint(st.choices[0])                           # back to both
    assert st.side_by_side and st.shown == [0, 1] and st.checkpoint == 0 and st.selected == 8
    assert set(st.neighbour_sets) == {0, 1} and list(st.neighbours) == list(st.neighbour_sets[0])
    st.clear()
    assert st.neighbour_sets == {} and st.shared_count() is None
    with pytest.raises(UsageError, match="compare mode takes exactly two checkpoints, got 3"):
        fake_state(views=3, compare=True)
    with pytest.raises(UsageError, match="side by side needs compare mode"):
        fake_state(views=3).show_side_by_side()
    with pytest.raises(UsageError, match="unknown checkpoint 'both'.*side by side"):
        st.set_checkpoint("both")


def test_pca_recovers_points_of_a_3d_subspace():
    rng = np.random.default_rng(3)
    y = rng.normal(size=(80, 3)) * [3.0, 2.0, 1.0]
    basis, _ = np.linalg.qr(rng.normal(size=(12, 3)))        # orthonormal columns in 12-D
    latents = y @ basis.T + rng.normal(size=12)             # embedded and shifted
    pts = project(latents, "pca")
    def pairwise(a):
        return np.linalg.norm(a[:, None] - a[None], axis=2)
    dy, dp = pairwise(y), pairwise(pts.astype(float))
    scale = dp.sum() / dy.sum()
    np.testing.assert_allclose(dp, dy * scale, atol=1e-4 * dp.max())
    assert np.isclose(np.abs(pts).max(), 1.0) and np.allclose(pts.mean(axis=0), 0, atol=1e-5)
    assert pca_3d(rng.normal(size=(5, 2))).shape == (5, 3)   # fewer than 3 dimensions: zero-padded
    assert np.array_equal(normalise(np.ones((4, 3))), np.zeros((4, 3)))


def test_tsne_projection_is_3d_in_the_cube_and_seeded():
    latents = np.random.default_rng(0).normal(size=(40, 5))
    a = project(latents, "tsne", seed=1)
    assert a.shape == (40, 3) and np.isclose(np.abs(a).max(), 1.0)
    np.testing.assert_array_equal(a, project(latents, "tsne", seed=1))
    with pytest.raises(UsageError, match="projection 'umap'"):
        project(latents, "umap")


def test_frame_and_thumbnail_images():
    frames = np.random.default_rng(0).integers(0, 256, (5, 3, 8, 6), dtype=np.uint8)
    big = frame_image(frames[0], 3)
    assert big.shape == (24, 18, 3)
    np.testing.assert_array_equal(big[::3, ::3], frames[0].transpose(1, 2, 0))
    grid = thumbnail_grid(frames, cols=4, pad=2)
    assert grid.shape == (2 * 10 + 2, 4 * 8 + 2, 3)
    np.testing.assert_array_equal(grid[12:20, 2:8], frames[4].transpose(1, 2, 0))  # row 1, col 0


# the viser wiring, driven without a browser
def test_app_reacts_to_clicks_menus_slider_and_play():
    from cody_tools.viewer.app import start_app

    st = fake_state(k=3, views=2, episodes=2, length=6)
    app = start_app(st, "127.0.0.1", 0)
    try:
        ui = app.open_session(app.server)   # drawn for every page, driven here without one
        st = ui.state                       # the session's own fork of the template
        assert app.port > 0 and app.url == f"http://127.0.0.1:{app.port}/"
        assert not ui.frame.visible and not ui.marker.visible
        origin = np.array([3.0, -3.0, 2.0])
        ui._on_click(SimpleNamespace(ray_origin=tuple(origin), ray_direction=tuple(st.points[4] - origin)))
        assert st.selected == 4 and ui.frame.visible and ui.thumbs.visible and ui.marker.visible
        np.testing.assert_allclose(ui.marker.position, st.points[4], atol=1e-6)
        assert ui.slider.value == st.position and "episode" in ui.info.content
        ui.checkpoint_menu.value = "other1"      # assigning runs the callbacks, as a user's choice does
        assert st.checkpoint == 1 and st.selected == 4
        np.testing.assert_allclose(np.asarray(ui.cloud.points, float), st.views[1].points, atol=2e-3)
        ui.color_menu.value = "episode"
        assert st.coloring == "episode" and "episode" in ui.legend.content
        ui.slider.value = 0
        assert st.position == 0 and st.rollouts.episodes[st.selected] == st.rollouts.episodes[4]
        ui._on_play()
        assert st.playing and ui.play.label == "Pause"
        deadline = time.time() + 5
        while st.playing and time.time() < deadline:
            time.sleep(0.05)
        assert not st.playing and st.position == 5 and ui.play.label == "Play" and ui.slider.value == 5
        ui._on_clear()
        assert st.selected is None and not ui.frame.visible
    finally:
        app.stop()


def test_app_compare_mode_selects_in_both_clouds_and_links_them():
    from cody_tools.viewer.app import start_app

    st = fake_state(k=4, compare=True, episodes=2, length=6, policy="random actions")
    app = start_app(st, "127.0.0.1", 0)
    try:
        ui = app.open_session(app.server)   # drawn for every page, driven here without one
        st = ui.state                       # the session's own fork of the template
        a, b = ui.slots
        assert a.frame.visible and b.frame.visible and not ui.link.visible and not ui.shared.visible
        np.testing.assert_allclose(a.frame.position, st.offset(0))
        np.testing.assert_allclose(b.frame.position, st.offset(1))
        assert (a.label.text, b.label.text) == ("first", "other1") and a.label.visible and b.label.visible
        assert "rollouts: random actions" in ui.header.content
        assert f"neighbour agreement: {st.agreement():.1f} of 4 (mean over 12 steps)" in ui.header.content
        assert ui.checkpoint_menu.value == "first and other1 side by side"
        origin = np.array([0.5, -6.0, 2.0])
        target = st.world_points(1)[7]                         # a click on the second cloud
        ui._on_click(SimpleNamespace(ray_origin=tuple(origin), ray_direction=tuple(target - origin)))
        assert st.selected == 7
        for slot, v in zip(ui.slots, (0, 1)):
            assert slot.marker.visible and slot.near.visible and slot.path is not None
            world = np.asarray(slot.frame.position) + np.asarray(slot.marker.position)
            np.testing.assert_allclose(world, st.world_points(v)[7], atol=1e-6)
            np.testing.assert_allclose(np.asarray(slot.near.points, float),
                                       st.views[v].points[st.neighbour_sets[v]], atol=2e-3)
        assert ui.link.visible
        np.testing.assert_allclose(ui.link.points[0], [st.world_points(0)[7], st.world_points(1)[7]], atol=1e-6)
        assert ui.shared.visible and f"{st.shared_count()} of 4 shared" in ui.shared.content
        assert [lb.visible for lb in ui.near_labels] == [True, True] and all(im.visible for im in ui.strips)
        assert "first" in ui.near_labels[0].content and "other1" in ui.near_labels[1].content
        ui.slider.value = 0                                   # scrubbing moves both markers
        row = st.selected
        assert st.position == 0 and row != 7
        for slot, v in zip(ui.slots, (0, 1)):
            np.testing.assert_allclose(np.asarray(slot.frame.position) + np.asarray(slot.marker.position),
                                       st.world_points(v)[row], atol=1e-6)
        ui.checkpoint_menu.value = "other1"                   # one checkpoint alone
        assert not st.side_by_side and a.frame.visible and not b.frame.visible and not a.label.visible
        np.testing.assert_allclose(a.frame.position, np.zeros(3))
        np.testing.assert_allclose(np.asarray(a.cloud.points, float), st.views[1].points, atol=2e-3)
        np.testing.assert_allclose(a.marker.position, st.views[1].points[row], atol=1e-6)
        assert not ui.link.visible and not ui.shared.visible and not ui.near_labels[1].visible
        ui.checkpoint_menu.value = st.choices[0]              # and both again
        assert st.side_by_side and b.frame.visible and ui.link.visible and ui.shared.visible
        np.testing.assert_allclose(np.asarray(a.cloud.points, float), st.views[0].points, atol=2e-3)
        ui._on_play()
        deadline = time.time() + 5
        while st.playing and time.time() < deadline:
            time.sleep(0.05)
        assert not st.playing and st.position == 5
        np.testing.assert_allclose(ui.link.points[0], [st.world_points(0)[st.selected],
                                                        st.world_points(1)[st.selected]], atol=1e-6)
        ui._on_clear()
        assert not ui.link.visible and not a.marker.visible and not b.marker.visible
    finally:
        app.stop()


# loading and the command line
def test_build_state_shares_rollouts_across_checkpoints(smoke_run, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    data = torch.load(smoke_run / "encoder.pt", weights_only=True)
    data["encoder"] = {k: v + 0.05 * torch.randn_like(v) if v.is_floating_point() else v
                       for k, v in data["encoder"].items()}
    save_edited(data, other / "encoder.pt")
    cfg = BrowseConfig([str(smoke_run), str(other / "encoder.pt")], episodes=2, seed=4, projection="pca",
                       show_progress=False)   # two checkpoints: random actions by default, side by side
    warnings = []
    st = build_state(cfg, warn=warnings.append)
    assert st.compare and st.side_by_side and st.policy == "random actions" and warnings == []
    assert cache_path(smoke_run / "encoder.pt", None, 2, 4).is_file()   # the shared rollout cache
    ro = collect(smoke_run, episodes=2, seed=4, policy="random", show_progress=False)
    np.testing.assert_array_equal(st.views[0].latents, ro.latents)
    np.testing.assert_allclose(st.views[1].latents, encode_rollouts(ro, load_encoder(other / "encoder.pt")),
                               rtol=CODY_TOL, atol=CODY_TOL)  # float32 sums in other batches
    assert not np.allclose(st.views[0].latents, st.views[1].latents)
    assert len({v.name for v in st.views}) == 2 and st.task == "cartpole-swingup"
    assert all(v.points.shape == (len(ro), 3) for v in st.views)


def test_check_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        with pytest.raises(UsageError, match=f"port {port} is already in use.*--port"):
            check_port("127.0.0.1", port)
    check_port("127.0.0.1", 0)


def test_cli_port_in_use_is_one_line(smoke_run):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        result = runner.invoke(cli_app, ["browse", str(smoke_run), "--port", str(port), "--projection", "pca"])
    one_line_error(result, f"port {port}", "--port")


def test_cli_refuses_state_sac_mixed_tasks_and_bad_options(smoke_run, state_run, tmp_path):
    one_line_error(runner.invoke(cli_app, ["browse", str(state_run)]), "state-sac", "no pixel encoder")
    walker = tmp_path / "walker"
    walker.mkdir()
    data = torch.load(smoke_run / "encoder.pt", weights_only=True)
    data["task"] = "walker-walk"
    save_edited(data, walker / "encoder.pt")
    one_line_error(runner.invoke(cli_app, ["browse", str(smoke_run), str(walker)]),
                   "one task", "cartpole-swingup", "walker-walk")
    one_line_error(runner.invoke(cli_app, ["browse", str(smoke_run), "--projection", "umap"]), "umap", "pca")
    one_line_error(runner.invoke(cli_app, ["browse", str(smoke_run), "--color", "speed"]), "speed", "qvel")
    one_line_error(runner.invoke(cli_app, ["browse", str(smoke_run), "--port", "70000"]), "70000")
    one_line_error(runner.invoke(cli_app, ["browse", str(tmp_path / "missing.pt")]), "missing.pt")


def test_browse_warns_when_a_compared_encoder_drives_the_rollouts(smoke_run, tmp_path, capsys):
    from cody_tools.viewer import browse

    other = tmp_path / "other"
    other.mkdir()
    torch.save(torch.load(smoke_run / "encoder.pt", weights_only=True), other / "encoder.pt")
    app = browse(BrowseConfig([str(smoke_run), str(other)], port=0, episodes=1, projection="pca", policy="trained",
                              show_progress=False), block=False)
    try:
        out, err = capsys.readouterr()
        assert app.template.compare and app.template.policy == f"policy {smoke_run / 'policy.pt'} (deterministic)"
        assert f"warning: the rollouts come from {smoke_run / 'policy.pt'}" in err and "drop --policy" in err
        assert "side by side" in out and app.template.policy in out
    finally:
        app.stop()


def test_cli_compare_takes_exactly_two_checkpoints_of_one_task(smoke_run, tmp_path):
    for given in ([str(smoke_run)], [str(smoke_run)] * 3):
        cli_one_line_error(runner.invoke(cli_app, ["browse", *given, "--compare"]),
                           "compare mode takes exactly two checkpoints", f"got {len(given)}")
    walker = tmp_path / "walker"
    walker.mkdir()
    data = torch.load(smoke_run / "encoder.pt", weights_only=True)
    data["task"] = "walker-walk"
    save_edited(data, walker / "encoder.pt")
    for flags in ([], ["--compare"], ["--no-compare"]):
        cli_one_line_error(runner.invoke(cli_app, ["browse", str(smoke_run), str(walker), *flags]),
                           "one task", "cartpole-swingup", "walker-walk")
    assert BrowseConfig(["a", "b"]).comparing and not BrowseConfig(["a", "b"], compare=False).comparing
    assert not BrowseConfig(["a"]).comparing and not BrowseConfig(["a", "b", "c"]).comparing
