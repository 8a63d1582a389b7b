"""`cody browse` serving several researchers at once: every page has its own selection and colouring,
a page that leaves frees its session, and the server's memory stays bounded over many interactions.

The browser tests drive real headless Chromium pages (``tests/browser_pages.py``) and read what
each page shows; the 8-page test runs `cody browse` as its own process, so that its resident
memory is the server's alone. The round trip of a click is measured by
scripts/bench_browse_clients.py (docs/performance.md), not here.
"""

from __future__ import annotations

import gc
import subprocess
import sys
import threading
import time
import weakref
from pathlib import Path

import numpy as np
import pytest

from helpers import wait_until

from cody_tools.analysis.rollouts import Rollouts
from cody_tools.viewer import CheckpointView, ViewerState, project

PAGES = 8
ROUNDS = 3                 # measured rounds after warm-up: each page clicks once and switches colouring
GROWTH_BOUND_MB = 0.25     # resident memory the server may gain per interaction after warm-up
REPO = Path(__file__).resolve().parent.parent


def small_state() -> ViewerState:
    rng = np.random.default_rng(0)
    n = 24
    ro = Rollouts(frames=rng.integers(0, 256, (n, 3, 8, 8), dtype=np.uint8),
                  latents=rng.normal(size=(n, 5)).astype(np.float32),
                  actions=rng.uniform(-1, 1, (n, 1)).astype(np.float32),
                  rewards=rng.uniform(0, 1, n).astype(np.float32),
                  episodes=np.repeat(np.arange(2), 12), steps=np.tile(np.arange(12), 2),
                  qpos=rng.normal(size=(n, 2)), qvel=rng.normal(size=(n, 2)))
    return ViewerState(ro, [CheckpointView("only", ro.latents, project(ro.latents, "pca"))], k=3,
                       task="cartpole-swingup", projection="pca")


def test_a_fork_has_its_own_selection_and_colouring_over_shared_arrays():
    template = small_state()
    a, b = template.fork(), template.fork()
    a.select(5)
    a.set_coloring("episode")
    assert a.selected == 5 and b.selected is None and template.selected is None
    assert b.coloring == template.coloring == "reward"
    assert a.views[0].latents is template.views[0].latents and a.rollouts is b.rollouts  # shared, not copied


# real pages
@pytest.fixture(scope="module")
def chromium():
    import browser_pages as pages

    if not pages.CHROMIUM.exists():
        pytest.skip(f"{pages.CHROMIUM} is missing (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        browser = pages.launch(p)
        try:
            yield browser
        finally:
            browser.close()


def click_some_point(page, targets: np.ndarray) -> int:
    """Click targets in turn until the page shows a newly selected row; return it."""
    import browser_pages as pages

    for xy in targets:
        row, _ = pages.click_and_wait(page, xy, timeout_s=8.0)
        if row is not None:
            return row
    raise AssertionError("no click selected a point")


@pytest.mark.browser
def test_two_pages_select_on_their_own_and_a_closed_page_frees_its_session(smoke_run, chromium):
    import browser_pages as pages
    from cody_tools.viewer import BrowseConfig, browse

    app = browse(BrowseConfig([str(smoke_run)], port=0, projection="pca", episodes=5, show_progress=False),
                 block=False)
    try:
        a = pages.open_page(chromium, app.url)
        assert wait_until(lambda: len(app.sessions) == 1, 10)
        session_a = app.session()
        b = pages.open_page(chromium, app.url)
        assert wait_until(lambda: len(app.sessions) == 2, 10)
        session_b = next(s for s in app.sessions.values() if s is not session_a)
        assert session_a.state is not session_b.state

        targets = pages.spread_order(pages.point_targets(a))
        row = click_some_point(a, targets)
        assert session_a.state.selected == row and pages.shown_row(a) == row
        time.sleep(0.5)  # time for a wrong broadcast to arrive
        assert session_b.state.selected is None and pages.shown_row(b) is None
        assert b.get_by_text("Click a point to select a step.").is_visible()

        pages.choose_coloring(b, "episode")
        assert session_b.state.coloring == "episode" and session_a.state.coloring == "reward"
        assert pages.legend_title(a) == "reward" and pages.shown_row(a) == row

        gone = weakref.ref(session_a)
        a.close()
        assert wait_until(lambda: len(app.sessions) == 1, 10), "the closed page kept its session"
        assert session_a.closed and next(iter(app.sessions.values())) is session_b
        del session_a
        assert click_some_point(b, targets[::-1]) == session_b.state.selected   # the other page goes on
        # viser lets go of a departed client's handle by the next event (here B's click)
        assert wait_until(lambda: gc.collect() is not None and gone() is None, 10), \
            "the closed page's session is still referenced"
        b.close()
        assert wait_until(lambda: not app.sessions, 10)
    finally:
        app.stop()


class BrowseProcess:
    """`cody browse` in a process of its own; ``lines`` collects its stderr (pages connecting, leaving)."""

    def __init__(self, run: Path) -> None:
        import browser_pages as pages

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cody_cli.main", "browse", str(run), "--port", "0", "--projection", "pca",
             "--episodes", "5"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        threading.Thread(target=self._read_stderr, daemon=True).start()
        self.url = None
        for line in self.proc.stdout:
            self.url = pages.parse_url(line)
            if self.url:
                break
        assert self.url, f"cody browse printed no address: {self.lines}"

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line.strip())

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.mark.slow
@pytest.mark.browser
def test_eight_pages_keep_their_own_selections_and_the_server_memory_stays_bounded(smoke_run, chromium):
    import browser_pages as pages

    server = BrowseProcess(smoke_run)
    try:
        opened = pages.open_pages(chromium, server.url, PAGES)
        assert wait_until(lambda: f"({PAGES} open)" in " ".join(server.lines), 10), server.lines
        targets = pages.spread_order(pages.point_targets(opened[0]))  # every page has the same camera
        assert len(targets) >= PAGES, f"only {len(targets)} blobs of points drawn"

        def round_of_clicks(shift: int) -> list[int]:
            """Each page clicks its own point; every page then still shows the row it selected."""
            rows = [click_some_point(page, np.roll(targets, -(i + shift), axis=0))
                    for i, page in enumerate(opened)]
            assert [pages.settled_row(page) for page in opened] == rows, "a click moved another page's selection"
            return rows

        def switch_colourings(shift: int) -> None:
            names = ["reward", "episode", "step"]
            want = [names[(i + shift) % 3] for i in range(PAGES)]
            for page, coloring in zip(opened, want):
                if pages.legend_title(page) != pages.LABELS[coloring]:
                    pages.choose_coloring(page, coloring)
            assert [pages.legend_title(page) for page in opened] == [pages.LABELS[c] for c in want]

        rows = round_of_clicks(0)                      # warm-up: every page's first selection and colouring
        assert len(set(rows)) >= PAGES // 2, rows       # the pages do hold different selections
        switch_colourings(1)
        before = pages.rss_mb(server.proc.pid)
        for r in range(ROUNDS):
            round_of_clicks(PAGES * (r + 1))
            switch_colourings(r + 2)
        interactions = ROUNDS * PAGES * 2
        growth = (pages.rss_mb(server.proc.pid) - before) / interactions
        assert growth < GROWTH_BOUND_MB, f"the server grew {growth:.3f} MB per interaction over {interactions}"

        for n, page in enumerate(opened, start=1):
            page.close()
            assert wait_until(lambda: f"left ({PAGES - n} open)" in " ".join(server.lines), 10), server.lines
    finally:
        server.stop()
