"""What a snapshot costs, the whole replay in snapshot.pt against episode files (issue #38).

`MUJOCO_GL=egl OMP_NUM_THREADS=1 python scripts/bench_snapshots.py` builds a paper-preset CoDy
Trainer per task, fills its replay with 100K env steps of real rendered frames from uniform random
actions (the episode store flushed after each episode, as ``Trainer.run`` does), then times:

- the snapshot at an evaluation (an episode just ended): as before (``replay.state_dict()`` in
  snapshot.pt) and now (``Trainer.save_checkpoints``: the episode files' list and the open episode);
- the snapshot after a signal, the open episode one step short of its end (the most it holds);
- resuming from each: ``load_snapshot`` and the replay rebuilt in a fresh buffer (files read from
  the page cache: they were just written);
- writing the episode files (all the flushes during the fill) and their size on disk;
- one episode through ``np.savez_compressed``, a level-1 npz, ``np.savez`` and ``torch.save``
  (the format chosen).

The frames are ``--rendered-episodes`` real episodes (rendering all 100K env steps takes over an
hour on a loaded 2-core CPU), played over and over: each file compresses alone, and deflate's
32 KB window spans under two frames, so a repeated episode compresses as a new one would.

Results go to docs/results/bench/snapshots.json (``--out``).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import subprocess
import tempfile
import time
import zipfile
from datetime import date
from pathlib import Path

import numpy as np
import torch

from cody_tools import runs
from cody_tools.checkpoints import load_snapshot, save_files
from cody_tools.config import make_config, resolve_task_settings
from cody_tools.replay import ReplayBuffer
from cody_tools.replay_files import EpisodeStore
from cody_tools.train import Trainer

TASKS = {"cartpole-balance": 100_000, "walker-walk": 100_000}  # env steps


def cpu_name() -> str:
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    return next((ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")),
                platform.processor())


def disk_bytes(folder: Path) -> int:
    """Bytes the files in ``folder`` take on disk (allocated blocks)."""
    return sum(p.stat().st_blocks * 512 for p in folder.iterdir() if p.is_file())


def written_bytes(run: Path) -> int:
    return sum((run / name).stat().st_size for name in (runs.ENCODER, runs.POLICY, runs.SNAPSHOT))


def old_save_checkpoints(t: Trainer) -> None:
    """``Trainer.save_checkpoints`` as it was before episode files: the whole replay in snapshot.pt."""
    save_files(t.checkpoint_files(t.replay.state_dict()))


def record(t: Trainer, episodes: int) -> list[list[tuple]]:
    """``episodes`` real episodes of uniform random actions: per step (action, reward, discount, frame)."""
    out = []
    for _ in range(episodes):
        step, steps = t.env.reset(), []
        steps.append((None, 0.0, 1.0, step.item))
        while not step.last:
            action = t.action_rng.uniform(t.env.action_low, t.env.action_high).astype(np.float32)
            step = t.env.step(action)
            steps.append((action, step.reward, step.discount, step.item))
        out.append(steps)
    return out


def fill(t: Trainer, episodes: list[list[tuple]], env_steps: int) -> float:
    """Play the recorded episodes, cycling, into the replay up to ``env_steps``, the store flushed
    after each episode's start as ``Trainer.run`` does; the seconds the flushes took. Ends on an
    episode's first item when ``env_steps`` is a multiple of the episode length."""
    flush_s, e = 0.0, 0
    while t.env_step < env_steps:
        steps = episodes[e % len(episodes)]
        if t.replay.episode_step < 0:
            t.replay.start_episode(steps[0][3])
        for i, (action, reward, discount, item) in enumerate(steps[1:], 2):
            t.replay.add(action, reward, discount, item)
            t.env_step += t.env.action_repeat
            if t.env_step >= env_steps and i < len(steps):  # stop inside an episode
                break
        else:
            e += 1
            t.replay.start_episode(episodes[e % len(episodes)][0][3])
            t0 = time.perf_counter()
            t.replay_store.flush(t.replay)
            flush_s += time.perf_counter() - t0
    return flush_s


def timed_snapshot(t: Trainer, save) -> dict:
    t0 = time.perf_counter()
    save()
    seconds = time.perf_counter() - t0
    return {"seconds": round(seconds, 3), "bytes": written_bytes(t.run_dir),
            "snapshot_bytes": (t.run_dir / runs.SNAPSHOT).stat().st_size}


def fresh_buffer(t: Trainer) -> ReplayBuffer:
    return ReplayBuffer(t.cfg.replay_capacity, t.env.item_shape, t.env.item_dtype, t.env.action_dim,
                        t.env.frame_stack)


def timed_restore(t: Trainer, episode_files: bool) -> float:
    """Seconds of ``load_snapshot`` and the replay rebuilt in a fresh buffer; checked equal."""
    buf = fresh_buffer(t)
    t0 = time.perf_counter()
    snap = load_snapshot(t.run_dir / runs.SNAPSHOT)
    if episode_files:
        EpisodeStore(t.run_dir / runs.REPLAY).restore(buf, snap["replay"])
    else:
        buf.load_state_dict(snap["replay"])
    seconds = time.perf_counter() - t0
    a, b = t.replay.arrays(t.replay.oldest, t.replay.n), buf.arrays(buf.oldest, buf.n)
    assert (buf.n, len(buf)) == (t.replay.n, len(t.replay)) and all(np.array_equal(a[k], b[k]) for k in a)
    return round(seconds, 3)


def formats(arrays: dict[str, np.ndarray]) -> dict:
    """One episode through each candidate file format: bytes, write and read seconds."""
    def savez_c(f):
        np.savez_compressed(f, **arrays)

    def savez(f):
        np.savez(f, **arrays)

    def tsave(f):
        torch.save({k: torch.from_numpy(v) for k, v in arrays.items()}, f)

    def zip1(f):
        with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
            for k, v in arrays.items():
                with z.open(f"{k}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, v, allow_pickle=False)

    readers = {"npz, deflate level 1": lambda f: dict(np.load(f, allow_pickle=False)),"np.savez_compressed": lambda f: dict(np.load(f, allow_pickle=False)),
               "np.savez": lambda f: dict(np.load(f, allow_pickle=False)),
               "torch.save": lambda f: torch.load(f, weights_only=True)}
    out = {}
    for name, write in (("np.savez_compressed", savez_c), ("npz, deflate level 1", zip1), ("np.savez", savez),
                        ("torch.save", tsave)):
        buf = io.BytesIO()
        t0 = time.perf_counter()
        write(buf)
        w = time.perf_counter() - t0
        t0 = time.perf_counter()
        readers[name](io.BytesIO(buf.getvalue()))
        out[name] = {"bytes": buf.tell(), "write_s": round(w, 3), "read_s": round(time.perf_counter() - t0, 3)}
    return out


def bench_task(task: str, env_steps: int, rendered: int, root: Path) -> dict:
    cfg = resolve_task_settings(make_config("paper", task=task, method="cody", progress=False,
                                            tensorboard=False))[2]
    run = root / task
    run.mkdir()
    t = Trainer(cfg, run, resume=False)
    try:
        t0 = time.perf_counter()
        episodes = record(t, rendered)
        render_s = time.perf_counter() - t0
        flush_s = fill(t, episodes, env_steps)
        files = t.replay_store.files
        last = files[-1]
        result = {
            "env_steps": t.env_step, "action_repeat": cfg.action_repeat, "items": t.replay.n,
            "transitions": len(t.replay), "ring_bytes": t.replay.nbytes,
            "rendered_episodes": rendered, "render_s": round(render_s, 1),
            "episode_files": {"count": len(files), "disk_bytes": disk_bytes(run / runs.REPLAY),
                              "raw_bytes": sum(f.count for f in files) * int(np.prod(t.env.item_shape)),
                              "write_s_total": round(flush_s, 2), "write_s_per_file": round(flush_s / len(files), 3)},
            "formats_one_episode": formats(t.replay.arrays(last.first, last.end)),
        }
        result["eval_old"] = timed_snapshot(t, lambda: old_save_checkpoints(t))
        result["restore_old_s"] = timed_restore(t, episode_files=False)
        result["eval_new"] = timed_snapshot(t, t.save_checkpoints)
        result["restore_new_s"] = timed_restore(t, episode_files=True)
        # a signal late in the next episode: its open part is the most the new snapshot holds
        fill(t, episodes, env_steps + cfg.episode_length - cfg.action_repeat)
        result["signal_env_step"] = t.env_step
        result["signal_open_items"] = t.replay.episode_step + 1
        result["signal_old"] = timed_snapshot(t, lambda: old_save_checkpoints(t))
        result["signal_new"] = timed_snapshot(t, t.save_checkpoints)
        result["restore_signal_new_s"] = timed_restore(t, episode_files=True)
        result["replay_disk_bytes"] = disk_bytes(run / runs.REPLAY)
    finally:
        t.close()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/results/bench/snapshots.json"))
    parser.add_argument("--tasks", nargs="*", default=list(TASKS))
    parser.add_argument("--env-steps", type=int, default=0, help="override the env steps per task (0: 100K)")
    parser.add_argument("--rendered-episodes", type=int, default=6,
                        help="real episodes rendered, then repeated to fill the replay")
    parser.add_argument("--root", type=Path, default=None, help="where the run folders go (default: a temp dir)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {"date": date.today().isoformat(), "cpu": cpu_name(), "cores": os.cpu_count(),
               "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "torch_threads": torch.get_num_threads(),
               "tasks": {}}
    with tempfile.TemporaryDirectory(dir=args.root) as root:
        for task in args.tasks:
            results["tasks"][task] = bench_task(task, args.env_steps or TASKS[task], args.rendered_episodes, Path(root))
            print(task, json.dumps(results["tasks"][task], indent=1), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
