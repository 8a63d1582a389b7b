"""Benchmarks of the training step: update time per method, replay sampling, env stepping.

Every figure comes from one process and one run, after warm-up, with the methods measured
round-robin so that machine noise hits them alike; ratios against pixel-sac are taken from
the same run.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from .agent import Agent
from .augment import random_shift
from .config import make_config
from .device import device_name, resolve_device
from .envs import get_task, make_env
from .errors import UsageError
from .methods import METHODS, get_method
from .replay import Batch, ReplayBuffer

BASELINE = "pixel-sac"


@dataclass
class BenchConfig:
    """What ``run_bench`` measures."""

    task: str = "cartpole-swingup"
    methods: list[str] = field(default_factory=lambda: ["cody", "curl", "pixel-sac"])
    batch: int = 128
    device: str = "auto"
    repeats: int = 10
    warmup: int = 2
    env_steps: int = 50
    amp: bool = False
    compile: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _stats(times_s: list[float]) -> dict[str, float]:
    ms = sorted(t * 1000 for t in times_s)
    q = np.percentile(ms, [25, 75]) if len(ms) > 1 else (ms[0], ms[0])
    return {"median": statistics.median(ms), "p25": float(q[0]), "p75": float(q[1]),
            "min": ms[0], "max": ms[-1], "n": len(ms)}


def _timed(fn: Callable[[], Any], device: torch.device) -> float:
    _sync(device)
    t0 = time.perf_counter()
    fn()
    _sync(device)
    return time.perf_counter() - t0


def _filled_replay(item_shape: tuple[int, ...], dtype, action_dim: int,
                   stack: int, device: torch.device, batch: int, episode_len: int) -> ReplayBuffer:
    """A replay of random items: sampling cost does not depend on what the frames show."""
    rng = np.random.default_rng(0)
    n = max(4 * batch, 2 * episode_len)
    replay = ReplayBuffer(n + episode_len, item_shape, dtype, action_dim, stack, device=device, seed=0)
    make_item = (lambda: rng.integers(0, 256, item_shape, dtype=np.uint8)) if dtype == np.uint8 else \
        (lambda: rng.standard_normal(item_shape).astype(np.float32))
    replay.start_episode(make_item())
    for i in range(n):
        replay.add(rng.uniform(-1, 1, action_dim).astype(np.float32), 0.5, 1.0, make_item())
        if (i + 1) % episode_len == 0:
            replay.start_episode(make_item())
    return replay


def _env_step_ms(task: str, steps: int) -> dict[str, float]:
    env = make_env(task, seed=0)
    rng = np.random.default_rng(0)
    times = []
    step = env.reset()
    for _ in range(steps):
        if step.last:
            step = env.reset()
        action = rng.uniform(env.action_low, env.action_high).astype(np.float32)
        t0 = time.perf_counter()
        step = env.step(action)
        times.append(time.perf_counter() - t0)
    env.close()
    out = _stats(times)
    out["action_repeat"] = env.action_repeat
    return out


def validate_methods(methods: list[str]) -> list[str]:
    """Known method names, pixel-sac added for the ratios."""
    for m in methods:
        get_method(m)
    return list(dict.fromkeys(methods + ([BASELINE] if BASELINE not in methods else [])))


def run_bench(cfg: BenchConfig, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Measure and return every figure as a JSON-compatible dict.

    Keys: ``device``, ``device_name``, ``torch``, ``threads``, ``batch``, ``task``, ``amp``,
    ``compile``, ``sample_aug_ms``, ``env_step_ms``, ``methods`` (per method:
    ``update_ms_median``, ``update_ms_p25``, ``update_ms_p75``, ``update_ms_min``,
    ``update_ms_max``, ``ratio_to_pixel_sac``).

    Raises:
        UsageError: an unknown task or method, a batch or repeat count below 1.
    """
    for name in ("batch", "repeats", "env_steps"):
        if getattr(cfg, name) < 1:
            raise UsageError(f"{name} must be at least 1, got {getattr(cfg, name)}")
    task = get_task(cfg.task)
    methods = validate_methods(list(cfg.methods))
    device = resolve_device(cfg.device)
    say = progress or (lambda _msg: None)
    torch.manual_seed(0)

    say(f"env steps ({cfg.env_steps}, rendering included)")
    env_ms = _env_step_ms(task.name, cfg.env_steps)
    state_env = make_env(task.name, seed=0, pixels=False)
    action_dim, state_shape = state_env.action_dim, state_env.obs_shape
    state_env.close()
    obs_shape = (9, 84, 84)

    say("replay sample + augmentation")
    pixel_replay = _filled_replay((3, 84, 84), np.uint8, action_dim, 3, device, cfg.batch,
                                  1000 // task.action_repeat)

    def sample_aug() -> None:
        b = pixel_replay.sample(cfg.batch)
        random_shift(b.obs)
        random_shift(b.next_obs)

    for _ in range(cfg.warmup):
        sample_aug()
    sample_ms = _stats([_timed(sample_aug, device) for _ in range(cfg.repeats)])

    agents: dict[str, Agent] = {}
    batches: dict[str, Batch] = {}
    for m in methods:
        spec = METHODS[m]
        tcfg = make_config("paper", task=task.name, method=m, amp=cfg.amp, compile=cfg.compile,
                           **cfg.overrides)
        if spec.pixels:
            agents[m] = Agent(tcfg, obs_shape, action_dim, device)
            batches[m] = pixel_replay.sample(cfg.batch)
        else:
            agents[m] = Agent(tcfg, state_shape, action_dim, device)
            batches[m] = _filled_replay(state_shape, np.float32, action_dim, 1, device, cfg.batch,
                                        1000 // task.action_repeat).sample(cfg.batch)
    say(f"warm-up ({cfg.warmup} updates per method)")
    for m in methods:
        for _ in range(cfg.warmup):
            agents[m].update(batches[m])
    times: dict[str, list[float]] = {m: [] for m in methods}
    for r in range(cfg.repeats):
        say(f"updates: round {r + 1}/{cfg.repeats}")
        for m in methods:
            times[m].append(_timed(lambda: agents[m].update(batches[m]), device))

    per_method = {m: _stats(times[m]) for m in methods}
    base = per_method[BASELINE]["median"]
    return {
        "task": task.name, "batch": cfg.batch, "device": str(device), "device_name": device_name(device),
        "torch": str(torch.__version__), "threads": torch.get_num_threads(),
        "amp": cfg.amp, "compile": cfg.compile, "repeats": cfg.repeats,
        "sample_aug_ms": _prefixed(sample_ms, "ms"),
        "env_step_ms": {**_prefixed(env_ms, "ms"), "action_repeat": env_ms["action_repeat"]},
        "methods": {m: {**_prefixed(s, "update_ms"), "ratio_to_pixel_sac": s["median"] / base}
                    for m, s in per_method.items()},
    }


def _prefixed(stats: dict[str, float], prefix: str) -> dict[str, float]:
    keys = ("median", "p25", "p75", "min", "max")
    return {f"{prefix}_{k}": round(float(stats[k]), 3) for k in keys}


def format_table(result: dict[str, Any]) -> str:
    """The figures of ``run_bench`` as a Markdown table plus a header line."""
    lines = [f"device {result['device']} ({result['device_name']}), torch {result['torch']}, "
             f"{result['threads']} threads, task {result['task']}, batch {result['batch']}, "
             f"amp {result['amp']}, compile {result['compile']}, {result['repeats']} repeats", "",
             "| method | update ms (median) | p25-p75 | min-max | x pixel-sac |", "|---|---|---|---|---|"]
    for m, s in result["methods"].items():
        lines.append(f"| {m} | {s['update_ms_median']:.1f} | {s['update_ms_p25']:.1f}-{s['update_ms_p75']:.1f} "
                     f"| {s['update_ms_min']:.1f}-{s['update_ms_max']:.1f} | {s['ratio_to_pixel_sac']:.2f} |")
    sa, env = result["sample_aug_ms"], result["env_step_ms"]
    lines += ["", f"replay sample + augmentation (obs and next_obs): {sa['ms_median']:.1f} ms median "
              f"({sa['ms_p25']:.1f}-{sa['ms_p75']:.1f})",
              f"env step (action repeat {env['action_repeat']}, rendering included): "
              f"{env['ms_median']:.1f} ms median ({env['ms_p25']:.1f}-{env['ms_p75']:.1f})"]
    return "\n".join(lines)
