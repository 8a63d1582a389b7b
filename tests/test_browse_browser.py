"""`cody browse` in headless Chromium: the cloud is drawn, a click selects a step, the frame panel opens.

The browser runs in-process (``browse(..., block=False)``), so the test reads the server's
``ViewerState`` directly to learn what a click selected. Set CODY_WRITE_DOCS=1 to refresh
docs/img/browse_screenshot.png.
"""

from __future__ import annotations

import io
import os
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1280, "height": 960}
DOCS_SHOT = Path(__file__).resolve().parent.parent / "docs" / "img" / "browse_screenshot.png"
# a frame picture shown in the panel: an <img> from a blob, as large as the enlarged 84x84 frame
FRAME_IMG_JS = ("() => Array.from(document.querySelectorAll('img')).some(i => i.src.startsWith('blob:')"
                " && i.naturalWidth === 252 && i.offsetParent !== null)")


def wait_until(cond: Callable[[], object], timeout: float, every: float = 0.1) -> bool:
    end = time.time() + timeout
    while time.time() < end:
        if cond():
            return True
        time.sleep(every)
    return bool(cond())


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


def test_click_selects_a_step_and_opens_the_frame_panel(smoke_run, chromium):
    from cody_tools.viewer import BrowseConfig, browse

    app = browse(BrowseConfig([str(smoke_run)], port=0, projection="pca", episodes=5, show_progress=False),
                 block=False)
    state = app.state
    try:
        page = chromium.new_page(viewport=VIEWPORT)
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=30_000)
        assert wait_until(lambda: len(app.server.get_clients()) > 0, 20), "the page never connected"
        page.get_by_text("Colour by").wait_for(timeout=20_000)
        for button in page.locator(".mantine-Notification-closeButton").all():  # "software WebGL" notice
            button.click()
        panel_left = page.get_by_text("cody browse").bounding_box()["x"] - 20

        left = int(panel_left)

        def scene_changed(before: np.ndarray) -> bool:
            return changed(before, shot(page))[:, :left].sum() > 50

        # wait for a render, then find the cloud's pixels: what changes when only the cloud is hidden
        background = shot(page)[-5, left - 10]
        assert wait_until(lambda: (np.abs(shot(page)[:, :left] - background).max(axis=2) > 40).sum() > 300, 20), \
            "nothing was drawn"
        time.sleep(1.0)
        shown = shot(page)
        app.cloud.visible = False
        assert wait_until(lambda: scene_changed(shown), 10), "hiding the cloud changed nothing"
        time.sleep(0.5)
        hidden = shot(page)
        app.cloud.visible = True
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
        assert app.frame.visible and app.thumbs.visible and state.panel_visible
        info = state.info()
        page.get_by_text(f"step {info['step']}", exact=False).first.wait_for(timeout=10_000)
        assert len(state.neighbours) == state.k
        time.sleep(1.0)  # let the marker, neighbours and trajectory render
        for button in page.locator(".mantine-Notification-closeButton").all():
            button.click()
        if os.environ.get("CODY_WRITE_DOCS") == "1":
            DOCS_SHOT.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(DOCS_SHOT))
        page.close()
    finally:
        app.stop()
