"""SB3's SAC on the shipped CoDy encoder against `cody transfer`, same budget: the table of docs/gym.md.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 python scripts/gym_sb3_vs_transfer.py --steps 10000 --seed 1

Both arms learn cartpole-swingup on the frozen shipped cartpole-balance CoDy encoder
(``checkpoints/cartpole-balance-cody``) for ``--steps`` environment steps, evaluated at step 0,
every ``--eval-every`` steps and at the end over ``--episodes`` deterministic episodes, on an
evaluation env seeded ``seed + 1_000_003`` as training's is:

- ``sb3``: Stable-Baselines3 SAC on ``EncodedObservation`` (latents in its replay), its
  hyperparameters set to the ``cpu`` preset's where SB3 has them (``SB3_SAC``);
- ``transfer``: ``cody transfer --src cartpole-balance --dst cartpole-swingup --preset cpu
  --baseline none`` (new SAC heads on cached latents, the toolkit's own SAC).

It writes ``<out>/sb3/{eval.csv,config.json}``, the transfer run's small files under
``<out>/transfer/`` (config.json, eval.csv, train.csv, run_info.json, transfer.json) and
``<out>/table.csv``; model files stay in a temporary folder.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import cody_tools
from cody_tools.seeding import derived_seeds
from cody_tools.transfer import TransferConfig, run_transfer

ROOT = Path(__file__).resolve().parent.parent
ENCODER = ROOT / "checkpoints" / "cartpole-balance-cody"
TASK = "cartpole-swingup"
INIT_STEPS = 1000  # the cpu preset's random steps before updates, in env steps
# SB3 SAC set to the cpu preset's SAC where SB3 exposes the setting (docs/gym.md lists what differs)
SB3_SAC = dict(learning_rate=1e-3, buffer_size=100_000, batch_size=64, tau=0.01, gamma=0.99, train_freq=1,
               gradient_steps=1, ent_coef="auto_0.1", target_update_interval=2,
               policy_kwargs=dict(net_arch=[1024, 1024]))
SMALL_FILES = ("config.json", "eval.csv", "train.csv", "run_info.json")


def machine() -> dict:
    """Where the numbers were measured."""
    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "torch_threads": torch.get_num_threads(), "load_average": list(os.getloadavg()),
            "torch": torch.__version__, "cody_tools": cody_tools.__version__}


def run_sb3(steps: int, seed: int, eval_every: int, episodes: int, out: Path) -> float:
    """Train SB3's SAC, evaluating as training does; write eval.csv and config.json; the wall time."""
    import stable_baselines3
    from stable_baselines3 import SAC

    import cody_tools.gym as cg

    env = cg.make(TASK, encoder=ENCODER)
    eval_env = cg.make(TASK, encoder=ENCODER)
    repeat = env.unwrapped.action_repeat
    at_start = machine()
    start = time.perf_counter()
    model = SAC("MlpPolicy", env, seed=seed, learning_starts=INIT_STEPS // repeat, verbose=0, device="cpu",
                **SB3_SAC)
    rows, eval_seed = [], derived_seeds(seed)["eval_env"]
    for step in range(0, steps + 1, eval_every):
        if step:
            model.learn(eval_every // repeat, reset_num_timesteps=False)
        returns = cg.episode_returns(eval_env, model, episodes, seed=eval_seed if step == 0 else None)
        rows.append({"step": step, "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
                     "episodes": episodes, "wall_time": round(time.perf_counter() - start, 3)})
        print(f"sb3 step {step}: {rows[-1]['return_mean']:.1f} ({rows[-1]['wall_time']:.0f} s)", flush=True)
    wall = time.perf_counter() - start
    env.close()
    eval_env.close()
    (out / "sb3").mkdir(parents=True, exist_ok=True)
    _write_csv(out / "sb3" / "eval.csv", rows)
    config = {"task": TASK, "encoder": str(ENCODER.relative_to(ROOT)), "steps": steps, "seed": seed,
              "agent_steps": steps // repeat, "learning_starts": INIT_STEPS // repeat, "sac": SB3_SAC,
              "eval_every": eval_every, "eval_episodes": episodes, "eval_seed": eval_seed,
              "stable_baselines3": stable_baselines3.__version__, "wall_seconds": round(wall, 1), "machine_at_start": at_start,
              "load_average_at_end": list(os.getloadavg())}
    (out / "sb3" / "config.json").write_text(json.dumps(config, indent=2, default=str) + "\n")
    return wall


def run_cody_transfer(steps: int, seed: int, eval_every: int, episodes: int, out: Path) -> float:
    """`cody transfer` with the same budget, in a temporary folder; copy its small files; the wall time."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TransferConfig(src="cartpole-balance", dst=TASK, ckpt=str(ENCODER), preset="cpu", steps=steps,
                             seed=seed, baseline="none", run_dir=tmp, progress=False,
                             overrides={"eval_every": eval_every, "eval_episodes": episodes,
                                        "tensorboard": False, "video_every": 0})
        at_start = machine()
        start = time.perf_counter()
        run_transfer(cfg)
        wall = time.perf_counter() - start
        seed_dir = Path(tmp) / f"seed{seed}"
        dest = out / "transfer"
        dest.mkdir(parents=True, exist_ok=True)
        for name in SMALL_FILES:
            shutil.copy(seed_dir / "transfer" / name, dest / name)
        shutil.copy(seed_dir / "transfer.json", dest / "transfer.json")
    info = json.loads((dest / "run_info.json").read_text())
    info.update({"script_wall_seconds": round(wall, 1), "script_machine_at_start": at_start,
                 "script_load_average_at_end": list(os.getloadavg())})
    (dest / "run_info.json").write_text(json.dumps(info, indent=2, sort_keys=True, default=str) + "\n")
    return wall


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _read_eval(path: Path) -> list[dict]:
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def write_table(out: Path, walls: dict[str, float]) -> None:
    """table.csv: one row per arm: return at each evaluation and wall time."""
    rows = []
    for arm, eval_csv in (("sb3", out / "sb3" / "eval.csv"), ("transfer", out / "transfer" / "eval.csv")):
        if not eval_csv.is_file():
            continue
        evals = _read_eval(eval_csv)
        row = {"arm": arm, **{f"return_at_{int(e['step'])}": round(e["return_mean"], 1) for e in evals}}
        row["wall_seconds"] = round(walls.get(arm, evals[-1]["wall_time"]), 1)
        rows.append(row)
    _write_csv(out / "table.csv", rows)
    print((out / "table.csv").read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000, help="env steps of each arm")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--eval-every", type=int, default=5000, help="env steps between evaluations")
    parser.add_argument("--episodes", type=int, default=5, help="episodes per evaluation")
    parser.add_argument("--arms", default="sb3,transfer", help="which to run: sb3, transfer or both")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "gym-cartpole")
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    walls = {}
    if "sb3" in args.arms:
        walls["sb3"] = run_sb3(args.steps, args.seed, args.eval_every, args.episodes, args.out)
    if "transfer" in args.arms:
        walls["transfer"] = run_cody_transfer(args.steps, args.seed, args.eval_every, args.episodes, args.out)
    if not walls.get("sb3") and (args.out / "sb3" / "config.json").is_file():
        walls["sb3"] = json.loads((args.out / "sb3" / "config.json").read_text())["wall_seconds"]
    if not walls.get("transfer") and (args.out / "transfer" / "run_info.json").is_file():
        walls["transfer"] = json.loads((args.out / "transfer" / "run_info.json").read_text())["script_wall_seconds"]
    write_table(args.out, walls)


if __name__ == "__main__":
    main()
