"""Many pages on one `cody browse`: `python scripts/bench_browse_clients.py RUN [--pages 8 --clicks 100]`.

Starts `cody browse RUN --projection pca` in its own process, opens ``--pages`` headless Chromium
pages on it and clicks points round-robin over the pages: each click's round trip is the time
from the click to the page showing the newly selected row in its panel (polled every 5 ms).
Every page also switches its colouring every ``--colour-every`` clicks. The server's resident
memory (VmRSS) is read after a warm-up (each page's first click and colouring) and after the
clicks, for its growth per interaction. Each page's first click is timed on its own
(``first_click_ms``, waited for up to 60 s): a page may do one-off work (shaders) on its first
selection. Prints one JSON object; ``--out`` also writes it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))  # the page driver is test code (tests/browser_pages.py)
COLOURINGS = ("reward", "episode", "step")


def start_server(run: str, episodes: int) -> tuple[subprocess.Popen, str]:
    """`cody browse` on any free port; returns the process and its address."""
    import browser_pages as pages

    proc = subprocess.Popen([sys.executable, "-m", "cody_cli.main", "browse", run, "--port", "0",
                             "--projection", "pca", "--episodes", str(episodes)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    for line in proc.stdout:
        url = pages.parse_url(line)
        if url:
            return proc, url
    raise RuntimeError("cody browse printed no address")


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="run folder or encoder.pt")
    parser.add_argument("--pages", type=int, default=8)
    parser.add_argument("--clicks", type=int, default=100)
    parser.add_argument("--colour-every", type=int, default=4, help="clicks of a page between colour switches")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    import browser_pages as pages

    proc, url = start_server(args.run, args.episodes)
    try:
        with sync_playwright() as p:
            browser = pages.launch(p)
            opened = pages.open_pages(browser, url, args.pages)
            targets = pages.spread_order(pages.point_targets(opened[0]))
            misses, trips, switches = 0, [], 0
            cursor = [i for i in range(args.pages)]   # each page walks the targets from its own start

            def click(i: int, timeout_s: float = 8.0) -> float | None:
                nonlocal misses
                for _ in range(len(targets)):
                    row, seconds = pages.click_and_wait(opened[i], targets[cursor[i] % len(targets)], timeout_s)
                    cursor[i] += args.pages
                    if row is not None:
                        return seconds
                    misses += 1
                raise RuntimeError(f"page {i}: no click selected a point")

            first = []
            for i in range(args.pages):                # warm-up: the first clicks, timed apart
                first.append(click(i, 60.0))
                pages.choose_coloring(opened[i], COLOURINGS[1])
            before = pages.rss_mb(proc.pid)
            start = time.perf_counter()
            for n in range(args.clicks):
                i = n % args.pages
                trips.append(click(i))
                if (n // args.pages) % args.colour_every == args.colour_every - 1:
                    pages.choose_coloring(opened[i], COLOURINGS[(n // args.pages) % len(COLOURINGS)])
                    switches += 1
            wall = time.perf_counter() - start
            after = pages.rss_mb(proc.pid)
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    ms = [t * 1000 for t in trips]
    interactions = len(trips) + switches
    result = {
        "machine": f"{cpu_model()}, {len(os.sched_getaffinity(0))} cores",
        "pages": args.pages, "clicks": len(trips), "colour_switches": switches, "missed_clicks": misses,
        "first_click_ms": [t * 1000 for t in first],
        "round_trip_ms": {"median": statistics.median(ms), "p95": percentile(ms, 95), "min": min(ms),
                          "max": max(ms)},
        "server_rss_mb": {"after_warmup": before, "after": after,
                          "growth_per_interaction_kb": (after - before) * 1024 / interactions},
        "wall_s": wall,
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
