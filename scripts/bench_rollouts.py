"""Time rollout collection in worker processes: `MUJOCO_GL=egl python scripts/bench_rollouts.py`.

Collects --episodes cartpole-balance episodes of random actions (``use_cache=False``) from the
shipped checkpoint in four configurations, each in a fresh subprocess so that ``LP_NUM_THREADS``
(the threads of Mesa's llvmpipe renderer) takes effect before anything renders:

    (a) workers=1, default render threads (how rollouts ran before workers)
    (b) workers=--workers, LP_NUM_THREADS = the cores (llvmpipe's default: the workers' until
        2026-12-17, when they began to default to one render thread each)
    (c) workers=1, LP_NUM_THREADS=1
    (d) workers=--workers, LP_NUM_THREADS=1 (spawned workers inherit it; what workers do by default)

The time is the wall time of ``collect`` alone (loading the encoder and starting the workers
included, importing torch not). Prints a Markdown table (seconds, speed-up against (a)), the
speed-up of (d) over (c), whether all four gave the same rollouts, and writes the figures as
JSON to --out when given.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHECKPOINT = ROOT / "checkpoints" / "cartpole-balance-cody"


def configs(workers: int) -> list[dict]:
    """The four configurations: name, label, worker count and LP_NUM_THREADS (None: unset)."""
    return [dict(name="a", label="workers=1, default render threads", workers=1, lp_num_threads=None),
            dict(name="b", label=f"workers={workers}, render threads = cores (the workers' default before "
                 "2026-12-17)", workers=workers, lp_num_threads=os.cpu_count()),
            dict(name="c", label="workers=1, LP_NUM_THREADS=1", workers=1, lp_num_threads=1),
            dict(name="d", label=f"workers={workers}, LP_NUM_THREADS=1", workers=workers, lp_num_threads=1)]


def child(args: argparse.Namespace) -> None:
    """Collect once and print the seconds and a digest of the rollouts as one JSON line."""
    from cody_tools.analysis.rollouts import Rollouts, collect

    start = time.perf_counter()
    ro = collect(args.checkpoint, episodes=args.episodes, policy="random", seed=args.seed, use_cache=False,
                 show_progress=False, workers=args.child)
    seconds = time.perf_counter() - start
    digest = hashlib.sha256()
    for f in fields(Rollouts):
        digest.update(getattr(ro, f.name).tobytes())
    print(json.dumps({"seconds": seconds, "digest": digest.hexdigest(), "steps": len(ro)}))


def run_config(cfg: dict, args: argparse.Namespace) -> dict:
    """Run one configuration in a fresh Python process; its figures."""
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env.pop("LP_NUM_THREADS", None)
    if cfg["lp_num_threads"] is not None:
        env["LP_NUM_THREADS"] = str(cfg["lp_num_threads"])
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(cfg["workers"]),
           "--episodes", str(args.episodes), "--seed", str(args.seed), "--checkpoint", str(args.checkpoint)]
    out = subprocess.run(cmd, env=env, check=True, stdout=subprocess.PIPE, text=True).stdout
    return {**cfg, **json.loads(out.strip().splitlines()[-1])}


def report(results: list[dict], args: argparse.Namespace) -> dict:
    """Print the Markdown table; the figures for the JSON file."""
    base = {r["name"]: r["seconds"] for r in results}
    for r in results:
        r["speedup_vs_a"] = base["a"] / r["seconds"]
    d_vs_c = base["c"] / base["d"]
    identical = len({r["digest"] for r in results}) == 1
    print(f"cartpole-balance, {args.episodes} episodes of random actions ({results[0]['steps']} steps), "
          f"{len(os.sched_getaffinity(0))} cores\n")
    print("| configuration | wall s | speed-up vs (a) |\n|---|---:|---:|")
    for r in results:
        print(f"| ({r['name']}) {r['label']} | {r['seconds']:.1f} | {r['speedup_vs_a']:.2f}x |")
    print(f"\n(d) vs (c): {d_vs_c:.2f}x; the same rollouts in all four: {'yes' if identical else 'NO'}")
    return {"episodes": args.episodes, "seed": args.seed, "checkpoint": str(args.checkpoint),
            "cores": len(os.sched_getaffinity(0)), "configs": results, "d_vs_c": d_vs_c, "identical": identical}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--workers", type=int, default=2, help="worker processes of (b) and (d)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", type=Path, default=CHECKPOINT)
    parser.add_argument("--out", type=Path, default=None, help="write the figures here as JSON")
    parser.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    results = []
    for cfg in configs(args.workers):
        print(f"({cfg['name']}) {cfg['label']} ...", file=sys.stderr, flush=True)
        results.append(run_config(cfg, args))
    figures = report(results, args)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
