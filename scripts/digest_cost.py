"""What the payload digest costs on a snapshot whose replay holds N pixel frames (docs/checkpoints.md).

    python scripts/digest_cost.py --frames 20000 --out /tmp/digest-cost

Times, in one process: the digest of the payload in memory (what save adds), writing the
snapshot, reading it memory-mapped without and with the digest check, and copying its replay
into a ring (what a resume does anyway). The file cache is warm for the reads.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cody_tools.checkpoints import SNAPSHOT_FORMAT, payload_digest, read_checkpoint, save_snapshot
from cody_tools.replay import ReplayBuffer


def timed(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000, help="replay items of 3x84x84 uint8")
    parser.add_argument("--out", type=Path, default=Path("/tmp/digest-cost"))
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(args.frames, (3, 84, 84), np.uint8, 1, 3)
    frame = rng.integers(0, 256, (3, 84, 84), dtype=np.uint8)
    buf.start_episode(frame)
    for _ in range(args.frames - 1):
        buf.add(np.zeros(1, np.float32), 0.0, 1.0, frame)
    state = {"replay": buf.state_dict(), "env_step": args.frames}
    path = args.out / "snapshot.pt"
    t_save, _ = timed(lambda: save_snapshot(path, state))
    t_digest, _ = timed(lambda: payload_digest({"format": SNAPSHOT_FORMAT, **state}))
    t_read, _ = timed(lambda: read_checkpoint(path, SNAPSHOT_FORMAT, mmap=True, verify=False))
    t_verified, data = timed(lambda: read_checkpoint(path, SNAPSHOT_FORMAT, mmap=True))
    ring = ReplayBuffer(args.frames, (3, 84, 84), np.uint8, 1, 3)
    t_copy, _ = timed(lambda: ring.load_state_dict(data["replay"]))
    size = path.stat().st_size / 1e6
    print(f"snapshot {size:.0f} MB ({args.frames} frames): save {t_save:.2f} s (digest included: "
          f"{t_digest:.2f} s), read mmap {t_read:.2f} s, read + digest check {t_verified:.2f} s, "
          f"replay copy into the ring {t_copy:.2f} s; digest {size / t_digest:.0f} MB/s")


if __name__ == "__main__":
    main()
