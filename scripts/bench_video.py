"""Seconds per evaluation video: one 1000-step cartpole episode rendered at 256 px to H.264.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_video.py [--repeats 3]

Times, on the shipped cartpole-balance CoDy policy, a plain evaluation episode (84x84
observations and actions, what every evaluation pays anyway) against the same episode recorded
as training records it (plus a 256 px render, the overlay and the encoder per step), and the
parts of the difference. Prints medians over the repeats.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable

import torch

from cody_tools.checkpoints import load_policy
from cody_tools.envs import make_env
from cody_tools.episodes import run_episode
from cody_tools.train import VIDEO_FPS, VIDEO_SIZE
from cody_tools.media import annotate, record_episode, write_video

POLICY = Path(__file__).resolve().parent.parent / "checkpoints" / "cartpole-balance-cody" / "policy.pt"


def median_s(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    pol = load_policy(POLICY)
    act = lambda obs: pol.act(obs, deterministic=True)  # noqa: E731
    env = make_env("cartpole-balance", seed=0, render_size=VIDEO_SIZE)
    frames = 1 + env.episode_length // env.action_repeat
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "eval.mp4"
        run_episode(env, act)  # warm-up: GL context, first passes
        plain = median_s(lambda: run_episode(env, act), args.repeats)
        recorded = median_s(lambda: write_video(out, VIDEO_FPS, lambda w: record_episode(env, act, VIDEO_SIZE, w)),
                            args.repeats)
        env.reset()
        render = median_s(lambda: [env.render(VIDEO_SIZE) for _ in range(frames)], args.repeats)
        frame = env.render(VIDEO_SIZE)
        overlay = median_s(lambda: [annotate(frame, "step 125  return 999.9") for _ in range(frames)], args.repeats)
        encode = median_s(lambda: write_video(out, VIDEO_FPS, lambda w: [w(frame) for _ in range(frames)]),
                          args.repeats)
        size_kb = out.stat().st_size / 1024
    env.close()
    print(f"cartpole-balance, {frames} frames of {VIDEO_SIZE} px, median of {args.repeats}")
    print(f"plain evaluation episode   {plain:6.2f} s")
    print(f"recorded episode (mp4)     {recorded:6.2f} s   extra {recorded - plain:.2f} s per video")
    print(f"  {VIDEO_SIZE} px renders alone     {render:6.2f} s")
    print(f"  overlay alone            {overlay:6.2f} s")
    print(f"  H.264 encoding alone     {encode:6.2f} s   ({size_kb:.0f} KB for a still frame)")


if __name__ == "__main__":
    main()
