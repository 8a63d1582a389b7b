"""Peak memory of saving and of restoring a replay snapshot: `python scripts/bench_snapshot_rss.py`.

Fills a ReplayBuffer of 100K pixel transitions (3x84x84 uint8 frames, about 2.1 GB), then
reports the process's resident memory before the snapshot and the peak while saving it
(VmHWM: all resident pages, file-backed ones of a memory-mapped file included) and the peak of
its anonymous memory (RssAnon, sampled every 2 ms: what cannot be dropped under pressure), and
the same for loading it into a fresh buffer in a new process. Run it against
another checkout with PYTHONPATH=<that checkout> to compare versions on one machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def _mem_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(field)


class AnonPeak:
    """Samples RssAnon in a thread while the ``with`` block runs; ``.mb`` is the peak."""

    def __enter__(self) -> "AnonPeak":
        self.mb, self._stop = _mem_mb("RssAnon"), threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(0.002):
            self.mb = max(self.mb, _mem_mb("RssAnon"))

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.mb = max(self.mb, _mem_mb("RssAnon"))


def _buffer(capacity: int):
    from cody_tools.replay import ReplayBuffer

    return ReplayBuffer(capacity, (3, 84, 84), np.uint8, 1, 3, seed=0)


def save(path: Path, capacity: int) -> dict:
    from cody_tools.checkpoints import save_snapshot

    buf, rng = _buffer(capacity), np.random.default_rng(0)
    frames = rng.integers(0, 256, (16, 3, 84, 84), dtype=np.uint8)
    buf.start_episode(frames[0])
    for i in range(capacity):
        buf.add(np.zeros(1, np.float32), 0.0, 1.0, frames[i % 16])
        if (i + 1) % 1000 == 0:
            buf.start_episode(frames[(i + 1) % 16])
    before, anon_before = _mem_mb("VmRSS"), _mem_mb("RssAnon")
    t0 = time.perf_counter()
    with AnonPeak() as anon:
        save_snapshot(path, {"replay": buf.state_dict()})
    return {"rss_before_mb": round(before), "peak_mb": round(_mem_mb("VmHWM")),
            "anon_before_mb": round(anon_before), "anon_peak_mb": round(anon.mb),
            "seconds": round(time.perf_counter() - t0, 1), "file_mb": round(path.stat().st_size / 2**20)}


def load(path: Path, capacity: int) -> dict:
    from cody_tools.checkpoints import load_snapshot

    buf = _buffer(capacity)
    before, anon_before = _mem_mb("VmRSS"), _mem_mb("RssAnon")
    t0 = time.perf_counter()
    with AnonPeak() as anon:
        buf.load_state_dict(load_snapshot(path)["replay"])
    return {"rss_before_mb": round(before), "peak_mb": round(_mem_mb("VmHWM")),
            "anon_before_mb": round(anon_before), "anon_peak_mb": round(anon.mb),
            "rss_after_mb": round(_mem_mb("VmRSS")), "seconds": round(time.perf_counter() - t0, 1),
            "transitions": len(buf)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=100_000)
    parser.add_argument("--phase", choices=["both", "save", "load"], default="both")
    parser.add_argument("--path", type=Path)
    args = parser.parse_args()
    if args.phase != "both":
        fn = save if args.phase == "save" else load
        print(json.dumps(fn(args.path, args.capacity)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "snapshot.pt"
        out = {}
        for phase in ("save", "load"):  # each in a fresh process, so VmHWM is its own
            res = subprocess.run([sys.executable, __file__, "--phase", phase, "--path", str(path),
                                  "--capacity", str(args.capacity)], check=True, capture_output=True, text=True)
            out[phase] = json.loads(res.stdout)
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
