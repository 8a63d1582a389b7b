"""`cody browse` in headless Chromium: the cloud is drawn, a click selects a step, the frame panel opens;
in compare mode a click on one cloud selects the step in both.

The browser runs in-process (``browse(..., block=False)``), so the test reads the page's own
session (``app.session()``: its ``ViewerState``) directly to learn what a click selected.
Set CODY_WRITE_DOCS=1 to refresh docs/img/browse_screenshot.png and docs/img/browse_compare.png.
"""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import save_edited, wait_until

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1280, "height": 960}
DOCS_SHOT = Path(__file__).resolve().parent.parent / "docs" / "img" / "browse_screenshot.png"
DOCS_COMPARE_SHOT = DOCS_SHOT.with_name("browse_compare.png")
# a frame picture shown in the panel: an <img> from a blob, as large as the enlarged 84x84 frame
FRAME_IMG_JS = ("() => Array.from(document.querySelectorAll('img')).some(i => i.src.startsWith('blob:')"
                " && i.naturalWidth === 252 && i.offsetParent !== null)")


def shot(page) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(np.int16)


def changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b).max(axis=2) > 40


def project_to_screen(point: np.ndarray, camera, width: float, height: float) -> np.ndarray:
    """Pixel position of a world point seen by a viser client's camera (OpenCV camera frame)."""
    from viser.transforms import SO3

    rot = SO3(np.asarray(camera.wxyz)).as_matrix()
    p = rot.T @ (np.asarray(point, float) - np.asarray(camera.position))
    f = (height / 2) / np.tan(camera.fov / 2)
    return np.array([width / 2 + f * p[0] / p[2], height / 2 + f * p[1] / p[2]])


@pytest.fixture(scope="module")
def chromium():
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def close_notifications(page) -> None:
    for button in page.locator(".mantine-Notification-closeButton").all():  # "software WebGL" notice
        button.click()


def open_page(chromium, app):
    """A page on the app, connected and drawn; returns it and the x where the side panel begins."""
    page = chromium.new_page(viewport=VIEWPORT)
    page.goto(app.url)
    page.wait_for_selector("canvas", timeout=30_000)
    assert wait_until(lambda: len(app.server.get_clients()) > 0, 20), "the page never connected"
    page.get_by_text("Colour by").wait_for(timeout=20_000)
    assert wait_until(lambda: len(app.sessions) > 0, 10), "the page got no session"
    close_notifications(page)
    left = int(page.get_by_text("cody browse").bounding_box()["x"] - 20)
    background = shot(page)[-5, left - 10]
    assert wait_until(lambda: (np.abs(shot(page)[:, :left] - background).max(axis=2) > 40).sum() > 300, 20), \
        "nothing was drawn"
    time.sleep(1.0)
    return page, left


def text_shown(page, text: str) -> bool:
    """Whether an element with ``text`` is on the page and visible (one check, no waiting).

    After a click on the canvas, Playwright's ``locator.wait_for`` sometimes never notices text
    that is already shown (seen in the compare test: the line was visible at the time-out), so
    the waits below poll with this instead.
    """
    found = page.get_by_text(text)
    return found.count() > 0 and found.first.is_visible()


def write_docs_shot(page, path: Path, height: int | None = None) -> None:
    """With CODY_WRITE_DOCS=1, save the page as a picture for the docs (``height``: a taller page)."""
    if os.environ.get("CODY_WRITE_DOCS") != "1":
        return
    if height is not None:
        page.set_viewport_size({"width": VIEWPORT["width"], "height": height})
        time.sleep(1.5)  # let the scene render at the new size
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))


def test_click_selects_a_step_and_opens_the_frame_panel(smoke_run, chromium):
    from cody_tools.viewer import BrowseConfig, browse

    app = browse(BrowseConfig([str(smoke_run)], port=0, projection="pca", episodes=5, show_progress=False),
                 block=False)
    try:
        page, left = open_page(chromium, app)
        ui = app.session()       # the page's own session
        state = ui.state
        background = shot(page)[-5, left - 10]

        def scene_changed(before: np.ndarray) -> bool:
            return changed(before, shot(page))[:, :left].sum() > 50

        # find the cloud's pixels: what changes when only the cloud is hidden
        shown = shot(page)
        ui.cloud.visible = False
        assert wait_until(lambda: scene_changed(shown), 10), "hiding the cloud changed nothing"
        time.sleep(0.5)
        hidden = shot(page)
        ui.cloud.visible = True
        assert wait_until(lambda: scene_changed(hidden), 10), "the cloud did not come back"
        time.sleep(0.5)
        shown = shot(page)
        cloud = changed(shown, hidden)
        cloud[:, left:] = False
        on_cloud = cloud & (np.abs(shown - background).max(axis=2) > 40)   # differs from the background
        assert on_cloud.sum() > 100, f"only {on_cloud.sum()} cloud pixels visible"

        # click inside drawn points (pixels whose 3x3 neighbourhood is all cloud), nearest the middle first
        inner = on_cloud.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                inner &= np.roll(np.roll(on_cloud, dy, axis=0), dx, axis=1)
        ys, xs = np.nonzero(inner if inner.any() else on_cloud)
        order = np.argsort((ys - np.median(ys)) ** 2 + (xs - np.median(xs)) ** 2)
        assert state.selected is None and not page.evaluate(FRAME_IMG_JS)
        clicked = None
        for j in order[:: max(1, len(order) // 8)][:8]:
            page.mouse.click(int(xs[j]), int(ys[j]))
            if wait_until(lambda: state.selected is not None, 4):
                clicked = np.array([xs[j], ys[j]], float)
                break
        assert clicked is not None, "no click selected a point"

        # the picked point is the one under the cursor, drawn where the camera puts it
        client = next(iter(app.server.get_clients().values()))
        box = page.locator("canvas").first.bounding_box()
        where = project_to_screen(state.points[state.selected], client.camera, box["width"], box["height"])
        assert np.linalg.norm(where + [box["x"], box["y"]] - clicked) < 25, (where, clicked)

        # the panel shows the frame, the step and its neighbours
        page.wait_for_function(FRAME_IMG_JS, timeout=15_000)
        assert ui.frame.visible and ui.thumbs.visible and state.panel_visible
        info = state.info()
        page.get_by_text(f"step {info['step']}", exact=False).first.wait_for(timeout=10_000)
        assert len(state.neighbours) == state.k
        time.sleep(1.0)  # let the marker, neighbours and trajectory render
        close_notifications(page)
        write_docs_shot(page, DOCS_SHOT)
        page.close()
    finally:
        app.stop()


def perturbed_copy(run: Path, folder: Path) -> Path:
    """A second checkpoint of the same task: the run's encoder with its weights shaken (seeded)."""
    import torch

    folder.mkdir()
    data = torch.load(run / "encoder.pt", weights_only=True)
    gen = torch.Generator().manual_seed(0)
    data["encoder"] = {k: v + 0.1 * torch.randn(v.shape, generator=gen) if v.is_floating_point() else v
                       for k, v in data["encoder"].items()}
    save_edited(data, folder / "encoder.pt")
    return folder


def test_compare_click_on_one_cloud_selects_the_step_in_both(smoke_run, chromium, tmp_path):
    from cody_tools.viewer import BrowseConfig, browse

    other = perturbed_copy(smoke_run, tmp_path / "shaken")
    app = browse(BrowseConfig([str(smoke_run), str(other)], port=0, projection="pca", episodes=5,
                              show_progress=False), block=False)
    try:
        assert app.template.compare and app.template.side_by_side and app.template.policy == "random actions"
        page, left = open_page(chromium, app)
        ui = app.session()
        state = ui.state
        page.get_by_text("neighbour agreement").wait_for(timeout=10_000)

        # where the camera draws every point of both clouds (at their world positions)
        client = next(iter(app.server.get_clients().values()))
        box = page.locator("canvas").first.bounding_box()
        corner = np.array([box["x"], box["y"]])
        def screen(p):
            return project_to_screen(p, client.camera, box["width"], box["height"]) + corner
        xy = np.array([screen(p) for v in (0, 1) for p in state.world_points(v)])
        n = len(state.rollouts)
        label_y = min(screen(state.offset(v) + [0, 0, 1.15])[1] for v in (0, 1))   # names above the clouds
        # click a point of the first cloud that no other point is drawn near, away from the labels
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.diag(np.full(2 * n, np.inf))
        isolation = gaps.min(axis=1)[:n]
        inside = (xy[:n, 0] > 10) & (xy[:n, 0] < left - 10) & (xy[:n, 1] > label_y + 10) & \
                 (xy[:n, 1] < box["y"] + box["height"] - 10)
        row = int(np.argmax(np.where(inside, isolation, -1)))
        assert inside[row] and isolation[row] > 12, (row, isolation[row])
        assert state.selected is None
        page.mouse.click(int(round(xy[row, 0])), int(round(xy[row, 1])))
        assert wait_until(lambda: state.selected is not None, 5), "the click selected nothing"

        # the server selected that step in both clouds, each with its own neighbours
        with ui.lock:  # the click's handler has finished drawing
            assert state.selected == row and state.side_by_side
            assert set(state.neighbour_sets) == {0, 1}
            assert all(len(v) == state.k for v in state.neighbour_sets.values())
            assert all(slot.marker.visible for slot in ui.slots) and ui.link.visible
            shared = f"{state.shared_count()} of {state.neighbour_count} shared"
        assert wait_until(lambda: text_shown(page, shared), 10), f"the page does not show {shared!r}"
        page.wait_for_function(FRAME_IMG_JS, timeout=15_000)
        for view in state.views:
            label = f"{view.name} · {state.k} nearest"
            assert wait_until(lambda: text_shown(page, label), 10), f"the page does not show {label!r}"
        time.sleep(1.0)  # let the markers, link and trajectories render
        close_notifications(page)
        write_docs_shot(page, DOCS_COMPARE_SHOT, height=1250)  # room for both neighbour strips
        page.close()
    finally:
        app.stop()
