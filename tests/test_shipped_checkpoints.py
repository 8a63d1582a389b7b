"""The trained checkpoints shipped in checkpoints/ (docs/checkpoints.md): loadable, consistent, working."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cody_tools.checkpoints import load_dynamics, load_encoder, load_policy
from cody_tools.config import config_from_dict, make_config
from cody_tools.envs import make_env
from cody_tools.episodes import run_episode
from cody_tools.envs import TASKS
from cody_tools.methods import METHODS
from cody_tools.evaluate import EvaluateConfig, policy_returns
from cody_tools.runs import parse_run_name

ROOT = Path(__file__).resolve().parent.parent / "checkpoints"
SHIPPED = {"cartpole-balance-cody": "cody", "cartpole-balance-pixel-sac": "pixel-sac",
           "cartpole-balance-rad": "rad", "walker-walk-cody": "cody"}
FILES = ("encoder.pt", "policy.pt", "config.json", "run_info.json", "eval.csv", "train.csv")
pytestmark = pytest.mark.usefixtures("one_thread")


def _eval_rows(folder: Path) -> list[dict]:
    with (folder / "eval.csv").open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_folder_is_complete(name):
    for file in FILES:
        assert (ROOT / name / file).is_file(), f"{ROOT / name / file} is missing"


def test_shipped_checkpoints_are_small():
    total = sum((ROOT / n / f).stat().st_size for n in SHIPPED for f in FILES)
    assert total < 100 * 2**20, f"shipped checkpoints take {total / 2**20:.1f} MB, the limit is 100 MB"


@pytest.mark.parametrize("name,method", SHIPPED.items())
def test_shipped_encoder_metadata(name, method):
    folder = ROOT / name
    enc = load_encoder(folder / "encoder.pt")
    cfg = json.loads((folder / "config.json").read_text())
    assert (enc.meta["task"], enc.meta["method"]) == parse_run_name(name, TASKS, METHODS) == (cfg["task"], method)
    assert enc.meta["config"] == cfg, "encoder.pt's config differs from config.json"
    assert cfg["steps"] == enc.meta["env_step"], "the checkpoint is not the end of its run"
    assert tuple(enc.meta["obs_shape"]) == (9, 84, 84)
    assert enc.meta["latent_dim"] == cfg["latent_dim"] == 50
    # the paper's networks, not a shrunk demo model
    paper = make_config("paper")
    for key in ("num_filters", "hidden_dim", "latent_dim", "frame_stack", "image_size"):
        assert cfg[key] == getattr(paper, key), key
    assert int(_eval_rows(folder)[-1]["step"]) == enc.meta["env_step"]
    # cody keeps its dynamics model (used by `cody markov`'s own-model error); the others have none
    assert (load_dynamics(folder / "encoder.pt") is not None) == (method == "cody")
    z = enc.encode(np.zeros((2, 9, 84, 84), dtype=np.uint8))
    assert z.shape == (2, 50) and np.isfinite(z).all()


def test_shipped_checkpoints_are_what_their_names_say():
    for name in ("cartpole-balance-cody", "walker-walk-cody"):
        cody = config_from_dict(json.loads((ROOT / name / "config.json").read_text()))
        assert (cody.encoder_update, cody.aux_lr) == ("separate", 1e-3), name  # 0.2's defaults
    walker = json.loads((ROOT / "walker-walk-cody" / "config.json").read_text())
    assert walker["steps"] >= 50_000 and walker["action_repeat"] == 2  # the minimum budget
    pixel_sac = json.loads((ROOT / "cartpole-balance-pixel-sac" / "config.json").read_text())
    assert "encoder_update" in pixel_sac, "a 0.1 pixel-sac run shifted its inputs: that is rad"
    rad = json.loads((ROOT / "cartpole-balance-rad" / "config.json").read_text())
    assert rad["method"] == "rad" and "relabelled" in rad  # 0.1's augmented pixel-sac, renamed


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_encoder_matches_encoder_file(name):
    folder = ROOT / name
    enc, pol = load_encoder(folder / "encoder.pt"), load_policy(folder / "policy.pt")
    assert pol.meta["env_step"] == enc.meta["env_step"]
    for key, value in enc.encoder.state_dict().items():
        assert torch.equal(value, pol.encoder.state_dict()[key]), key


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_acts_as_logged_and_beats_random_actions(name):
    """A deterministic episode near the return the run's last evaluation logged and well above
    uniform random actions on the same environment; a short deterministic episode repeats exactly.

    One full episode per arm (walker's take most of a minute each on a busy 2-core machine):
    the policy and the env seed are fixed, so the return is a fixed number, not a sample.
    """
    folder = ROOT / name
    pol = load_policy(folder / "policy.pt")
    final = float(_eval_rows(folder)[-1]["return_mean"])
    c = pol.meta["config"]

    def episode(seed: int, length: int) -> float:
        env = make_env(pol.meta["task"], seed=seed, frame_stack=c["frame_stack"], image_size=c["image_size"],
                       action_repeat=c["action_repeat"], episode_length=length)
        return run_episode(env, pol.act)

    short = c["episode_length"] // 10
    assert episode(12, short) == pytest.approx(episode(12, short), abs=1e-6), "a deterministic episode is not repeatable"
    ret = episode(11, c["episode_length"])
    rand = policy_returns(EvaluateConfig(str(folder), policy="random", episodes=1, seed=11, show_progress=False))
    assert ret > 2 * rand.mean, f"return {ret:.1f} against random actions' {rand.returns}"
    assert ret > 0.8 * final, f"return {ret:.1f} falls far below the logged {final:.0f}"


def test_every_shipped_folder_is_checked_here():
    # run folders that cody train and cody transfer write end in -seed<N>; the shipped ones do not
    found = {p.name for p in ROOT.iterdir() if p.is_dir() and (p / "config.json").is_file()
             and parse_run_name(p.name, TASKS, METHODS) and not p.name[-1].isdigit()}
    assert found == set(SHIPPED)
