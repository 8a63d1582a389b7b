"""The trained checkpoints shipped in checkpoints/ (docs/checkpoints.md): loadable, consistent, working,
and sealed with their payload digests without a weight changed."""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from cody_tools.checkpoints import DIGEST_KEY, load_dynamics, load_encoder, load_policy, payload_digest
from cody_tools.config import config_from_dict, make_config
from cody_tools.envs import make_env
from cody_tools.episodes import run_episode
from cody_tools.envs import TASKS
from cody_tools.methods import METHODS
from cody_tools.errors import CheckpointError
from cody_tools.evaluate import EvaluateConfig, policy_returns
from cody_tools.runs import parse_run_name
from helpers import f32_tol, one_line_error

# float32 rounding through the encoder (its longest sum 35*35*32, 6 layers) and 3 layers of heads
OUTPUT_TOL = f32_tol(35 * 35 * 32, layers=9)
from shipped_reference import load_reference, outputs

ROOT = Path(__file__).resolve().parent.parent / "checkpoints"
SHIPPED = {"cartpole-balance-cody": "cody", "cartpole-balance-pixel-sac": "pixel-sac",
           "cartpole-balance-rad": "rad", "walker-walk-cody": "cody", "cartpole-balance-non-pred": "non-pred",
           "cartpole-balance-sac-ae": "sac-ae", "cartpole-balance-curl": "curl"}
FILES = ("encoder.pt", "policy.pt", "config.json", "run_info.json", "eval.csv", "train.csv")
pytestmark = pytest.mark.usefixtures("one_thread")


def _eval_rows(folder: Path) -> list[dict]:
    with (folder / "eval.csv").open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_folder_is_complete(name):
    for file in FILES:
        assert (ROOT / name / file).is_file(), f"{ROOT / name / file} is missing"


# A source at the paper's networks is about 25 MB (encoder.pt 12.7, policy.pt 12.4: the actor repeats
# the encoder); a snapshot or a replay buffer copied by mistake is 75 MB or more. The total leaves
# room for the campaign's sources (#41: non-pred, curl, sac-ae) and no more.
FOLDER_LIMIT_MB, TOTAL_LIMIT_MB = 30, 175


def test_shipped_checkpoints_are_small():
    sizes = {n: sum((ROOT / n / f).stat().st_size for f in FILES) / 2**20 for n in SHIPPED}
    for name, size in sizes.items():
        assert size < FOLDER_LIMIT_MB, f"{name} takes {size:.1f} MB, the limit per folder is {FOLDER_LIMIT_MB} MB"
    total = sum(sizes.values())
    assert total < TOTAL_LIMIT_MB, f"shipped checkpoints take {total:.1f} MB, the limit is {TOTAL_LIMIT_MB} MB"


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
    # a method with a dynamics model (cody, non-pred) keeps it (`cody markov`'s own-model error)
    assert (load_dynamics(folder / "encoder.pt") is not None) == METHODS[method].uses_dynamics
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


# #41's sources, float32 on the AVX2 machine: each is trained as the shipped CoDy it is compared with
CAMPAIGN_SOURCES = ("cartpole-balance-non-pred", "cartpole-balance-sac-ae", "cartpole-balance-curl")


@pytest.mark.parametrize("name", CAMPAIGN_SOURCES)
def test_campaign_source_has_the_shipped_codys_config_but_its_method_and_precision(name):
    """#41: a source is trained as the shipped CoDy, in every field that existed then."""
    cody = json.loads((ROOT / "cartpole-balance-cody" / "config.json").read_text())
    source = json.loads((ROOT / name / "config.json").read_text())
    cody["aux_lr"] = cody.pop("encoder_lr")  # renamed since, same meaning
    differ = {k for k in cody if cody[k] != source.get(k)}
    assert differ == {"method", "amp"}, differ
    assert (source["method"], source["amp"], cody["amp"]) == (SHIPPED[name], False, True)
    # the fields added since hold values that train as before: `augment` (extra shifts for a method
    # that does not shift; these shift anyway or not at all by their method), no videos; the
    # decoder's settings are read by sac-ae only
    added = set(source) - set(cody)
    assert added == {"augment", "video_every", "decoder_lr", "decoder_latent_lambda", "decoder_weight_lambda"}, added
    assert (source["augment"], source["video_every"]) == (False, -1)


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


# sealed with their digests (#37), weights unchanged -------------------------------------------------
def _raw(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def reference() -> dict:
    """tests/data/shipped_outputs.json: the files' payloads and outputs before they were sealed."""
    return load_reference()


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_files_are_sealed_and_hold_the_payloads_they_held_before(name, reference):
    for file in ("encoder.pt", "policy.pt"):
        data = _raw(ROOT / name / file)
        assert data[DIGEST_KEY] == payload_digest(data), f"{name}/{file}: not sealed, or sealed wrong"
        # the digest covers every tensor's bytes and every other value: equal to the unsealed file's
        assert payload_digest(data) == reference["checkpoints"][name]["files"][file]["payload_digest"], file


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoints_compute_what_they_computed_before_sealing(name, reference):
    """Latents, deterministic actions and CoDy's predicted next latents of the recorded inputs.

    Within float32's rounding, not bit for bit: another CPU's kernels (another blocking of the same
    ISA, too) sum in another order. The weights themselves are compared exactly by the payload test
    above; on the machine that sealed them the outputs were bit-equal."""
    now = outputs(ROOT / name)
    recorded = reference["checkpoints"][name]["outputs"]
    assert sorted(now) == sorted(recorded)
    for key, value in now.items():
        np.testing.assert_allclose(value, recorded[key], rtol=OUTPUT_TOL, atol=OUTPUT_TOL, err_msg=f"{name}: {key}")


@pytest.mark.parametrize("name", SHIPPED)
def test_a_byte_flipped_at_three_quarters_of_a_shipped_file_is_refused(name, tmp_path):
    from typer.testing import CliRunner

    from cody_cli.main import app

    for file, load in (("encoder.pt", load_encoder), ("policy.pt", load_policy)):
        damaged = bytearray((ROOT / name / file).read_bytes())
        damaged[len(damaged) * 3 // 4] ^= 0x10
        path = tmp_path / file
        path.write_bytes(bytes(damaged))
        with pytest.raises(CheckpointError) as err:
            load(path)
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith(f"{path}: damaged"), msg
        one_line_error(CliRunner().invoke(app, ["inspect", str(path)]), str(path), "damaged")


def _seal_script():
    spec = importlib.util.spec_from_file_location("seal_checkpoints", ROOT.parent / "scripts" / "seal_checkpoints.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_seal_script_seals_an_old_file_once_and_refuses_a_damaged_one(tmp_path):
    seal = _seal_script().seal
    sealed = Path(shutil.copy(ROOT / "cartpole-balance-rad" / "encoder.pt", tmp_path / "encoder.pt"))
    before = hashlib.sha256(sealed.read_bytes()).hexdigest()
    assert seal(sealed) == "already sealed, unchanged"
    assert hashlib.sha256(sealed.read_bytes()).hexdigest() == before
    # a file as written before digests existed: sealed with the same payload, then left alone
    data = _raw(sealed)
    old = tmp_path / "old" / "encoder.pt"
    old.parent.mkdir()
    torch.save({k: v for k, v in data.items() if k != DIGEST_KEY}, old)
    assert seal(old).startswith("sealed")
    assert payload_digest(_raw(old)) == payload_digest(data) and _raw(old)[DIGEST_KEY] == data[DIGEST_KEY]
    after = hashlib.sha256(old.read_bytes()).hexdigest()
    assert seal(old) == "already sealed, unchanged" and hashlib.sha256(old.read_bytes()).hexdigest() == after
    # a sealed file damaged since is not sealed again (that would hide the damage)
    damaged = bytearray(sealed.read_bytes())
    damaged[len(damaged) * 3 // 4] ^= 0x10
    sealed.write_bytes(bytes(damaged))
    with pytest.raises(CheckpointError, match="damaged"):
        seal(sealed)
