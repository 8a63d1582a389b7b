"""Headless Chromium pages on a running `cody browse`, driven as a researcher would: click points,
read the selection the page shows, switch the colouring.

For tests/test_browse_clients.py and scripts/bench_browse_clients.py (test code, not the library:
it is not installed); needs playwright (the ``test`` extra) and Debian's chromium. Everything here
reads the page, not the server.
"""

from __future__ import annotations

import io
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from cody_tools.analysis.coloring import LABELS

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
                 # several pages at once: none is paused for being behind another
                 "--disable-renderer-backgrounding", "--disable-background-timer-throttling",
                 "--disable-backgrounding-occluded-windows"]
VIEWPORT = {"width": 900, "height": 700}
GIZMO = 80   # px: viser's orientation axes, bottom left of the scene
CLOSE_NOTICES_JS = "() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"
ROW_JS = "() => { const m = document.body.innerText.match(/\\brow (\\d+)/); return m ? Number(m[1]) : null; }"
ROW_CHANGED_JS = ("(before) => { const m = document.body.innerText.match(/\\brow (\\d+)/);"
                  " return m !== null && Number(m[1]) !== before; }")


def launch(playwright: Any) -> Any:
    """A headless Chromium (software WebGL) from ``sync_playwright()``."""
    return playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)


def screenshot(page: Any) -> np.ndarray:
    """(H, W, 3) int16 pixels of the page."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(np.int16)


def open_page(browser: Any, url: str, timeout_s: float = 180.0) -> Any:
    """A new page (its own browser context) on ``url``, its panel built and its cloud drawn.

    Returns:
        The page; ``page.scene_width`` is the width of the scene left of the side panel.
    """
    return open_pages(browser, url, 1, timeout_s)[0]


def open_pages(browser: Any, url: str, n: int, timeout_s: float = 180.0) -> list[Any]:
    """``n`` pages on ``url``, each in its own browser context, loading side by side; returned
    once each has its panel built and its cloud drawn (see ``open_page``)."""
    opened = [browser.new_page(viewport=VIEWPORT) for _ in range(n)]
    for page in opened:
        page.goto(url, wait_until="commit")
    for page in opened:
        _wait_drawn(page, url, timeout_s)
    return opened


def _wait_drawn(page: Any, url: str, timeout_s: float) -> None:
    page.wait_for_selector("canvas", timeout=timeout_s * 1000)
    page.get_by_text("Colour by").wait_for(timeout=timeout_s * 1000)
    page.bring_to_front()
    page.evaluate(CLOSE_NOTICES_JS)   # the "software WebGL" notice (a script click waits for no frame)
    page.scene_width = int(page.get_by_text("cody browse").first.bounding_box()["x"] - 20)
    end = time.time() + timeout_s
    while len(point_targets(page)) == 0:
        if time.time() > end:
            raise TimeoutError(f"nothing was drawn on {url} in {timeout_s:.0f} s")
        time.sleep(0.3)


def point_targets(page: Any) -> np.ndarray:
    """(N, 2) pixel positions (x, y) to click: the middle of each drawn blob of points.

    Blobs are the connected regions of the scene whose colour differs from the background;
    each position is a pixel of its blob (the one nearest the blob's centroid).
    """
    from scipy import ndimage

    pixels = screenshot(page)[:, :page.scene_width]
    background = pixels[-5, -10]
    on = np.abs(pixels - background).max(axis=2) > 40
    on[:8], on[-8:], on[:, :8], on[:, -8:] = False, False, False, False   # edges: not the scene
    on[-GIZMO:, :GIZMO] = False                                           # the axes in the corner
    labels, n = ndimage.label(on)
    targets = []
    for blob in range(1, n + 1):
        ys, xs = np.nonzero(labels == blob)
        if len(ys) < 6:
            continue
        j = int(np.argmin((ys - ys.mean()) ** 2 + (xs - xs.mean()) ** 2))
        targets.append((int(xs[j]), int(ys[j])))
    return np.array(targets, dtype=np.int64).reshape(-1, 2)


def spread_order(targets: np.ndarray) -> np.ndarray:
    """The targets reordered so that consecutive ones lie far apart (left half, right half, ...)."""
    by_x = targets[np.argsort(targets[:, 0], kind="stable")]
    half = (len(by_x) + 1) // 2
    out = np.empty_like(by_x)
    out[0::2], out[1::2] = by_x[:half], by_x[half:]
    return out


def shown_row(page: Any) -> int | None:
    """The row of the selected step that the page's panel shows (None: nothing selected)."""
    return page.evaluate(ROW_JS)


def settled_row(page: Any, settle_s: float = 0.5) -> int | None:
    """``shown_row`` once the page is in front and has had ``settle_s`` to apply what it was sent."""
    page.bring_to_front()
    time.sleep(settle_s)
    return shown_row(page)


def click_and_wait(page: Any, xy: np.ndarray, timeout_s: float = 10.0) -> tuple[int | None, float]:
    """Click a pixel and wait until the page shows a selected row other than the one before.

    Returns:
        The row now shown and the seconds from the click to it on the page (None and the
        timeout when the page showed no new row in time: the click picked nothing new).
    """
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    page.bring_to_front()
    before = shown_row(page)
    start = time.perf_counter()
    page.mouse.click(int(xy[0]), int(xy[1]))
    try:
        page.wait_for_function(ROW_CHANGED_JS, arg=before, polling=5, timeout=timeout_s * 1000)
    except PlaywrightTimeout:
        return None, timeout_s
    return shown_row(page), time.perf_counter() - start


LEGEND_JS = ("() => { const b = document.querySelector('div[style*=\"font-size:0.8em\"] > b');"
             " return b ? b.innerText : null; }")


def legend_title(page: Any) -> str | None:
    """The title of the page's colour legend (e.g. ``reward``, ``episode``)."""
    return page.evaluate(LEGEND_JS)


def choose_coloring(page: Any, coloring: str, timeout_s: float = 10.0) -> None:
    """Pick one of the general colourings in the page's Colour by menu and wait for its legend."""
    page.bring_to_front()
    page.get_by_label("Colour by", exact=True).click()
    page.get_by_role("option", name=coloring, exact=True).click()
    end = time.time() + timeout_s
    while legend_title(page) != LABELS[coloring]:
        if time.time() > end:
            raise TimeoutError(f"the legend shows {legend_title(page)!r}, not {LABELS[coloring]!r}")
        time.sleep(0.02)


def rss_mb(pid: int) -> float:
    """Resident memory of a process (VmRSS) in MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def parse_url(line: str) -> str | None:
    """The address in `cody browse`'s 'open http://...' line."""
    m = re.search(r"open (http://\S+)", line)
    return m.group(1) if m else None
