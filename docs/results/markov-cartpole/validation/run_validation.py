"""The history gain's validation cases on the shipped cartpole encoders (docs/metrics.md).

Collects (or reads from the cache `cody markov` uses) random-action rollouts of the shipped CoDy
checkpoint, builds the cases of ``cody_tools.analysis.validation`` for each encoder given, and
prints each regressor's history gain per case and partition (each one of 3 folds, every episode
held out once), which claims hold, and the wall time of
each ``measure`` call. Writes gains.json beside this file (or --out).

    OMP_NUM_THREADS=1 MUJOCO_GL=egl python docs/results/markov-cartpole/validation/run_validation.py \
        --episodes 50 --splits 2 --models ridge,mlp --encoders cody,pixel-sac,rad

gains.json was made with --splits 2 for CoDy and, to save an hour of MLP fits, --splits 1 for
RAD (a second run) and for pixel-sac's MLP (the run stopped after its first partition).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from cody_tools.analysis.markov_run import markov_data
from cody_tools.analysis.rollouts import collect, encode_rollouts
from cody_tools.analysis.validation import check_claims, history_gains, repeated_frame_latents, validation_cases
from cody_tools.encoders import open_encoder

ROOT = Path(__file__).resolve().parents[4]
HERE = Path(__file__).resolve().parent


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--splits", type=int, default=2, help="partitions (seeds 0..N-1)")
    p.add_argument("--history", type=int, default=4)
    p.add_argument("--models", default="ridge,mlp")
    p.add_argument("--encoders", default="cody,pixel-sac,rad")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--rollout-seed", type=int, default=0, help="seed of the rollouts (0: those of `cody markov`)")
    p.add_argument("--trim", type=float, default=0.0, help="gains as trimmed means (gains.json: 0, plain means)")
    p.add_argument("--out", default=str(HERE / "gains.json"))
    args = p.parse_args()

    # rollouts: with seed 0, the cache of `cody markov checkpoints/cartpole-balance-cody ...` (random actions)
    first = ROOT / "checkpoints" / "cartpole-balance-cody"
    t0 = time.perf_counter()
    ro = collect(first, episodes=args.episodes, policy="random", seed=args.rollout_seed,
                 workers=args.workers)
    print(f"rollouts: {args.episodes} episodes, {len(ro)} rows, {time.perf_counter() - t0:.0f} s", flush=True)
    data = markov_data(ro, "cartpole-balance")

    doc = {"machine": platform.processor() or platform.machine(), "episodes": args.episodes,
           "rollout_seed": args.rollout_seed, "history": args.history, "rows": len(ro), "results": []}
    for name in args.encoders.split(","):
        enc = open_encoder(ROOT / "checkpoints" / f"cartpole-balance-{name}")
        latent = encode_rollouts(ro, enc)
        frozen = repeated_frame_latents(ro, enc)
        cases = validation_cases(data.state, data.position_dims, latent, frozen)
        for model in args.models.split(","):
            for split in range(args.splits):
                t0 = time.perf_counter()
                gains = history_gains(cases, data, history=args.history, model=model, seed=split,
                                      trim=args.trim)
                wall = time.perf_counter() - t0
                held = {c.describe(): ok for c, ok in check_claims(gains).items()}
                doc["results"].append({"encoder": name, "model": model, "split": split, "wall_s": round(wall, 1),
                                       "gains": {k: round(v, 4) for k, v in gains.items()}, "claims": held})
                print(f"{name} {model} split {split}: {wall:.0f} s", flush=True)
                for k, v in gains.items():
                    print(f"    {k:28s} {v:+.4f}")
                for k, ok in held.items():
                    print(f"    {'ok  ' if ok else 'FAIL'} {k}")
                Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
