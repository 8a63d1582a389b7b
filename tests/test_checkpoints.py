"""Checkpoint files (encoder.pt, policy.pt), safe loading, atomic writes and metric checks."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
import torch

from helpers import TINY_NETS, TINY_TOL, f32_tol

ACT_TOL = f32_tol(35 * 35 * 8, layers=9)  # the tiny encoder's rounding, then the actor's 3 layers

import cody_tools
from cody_tools.agent import Agent
from cody_tools.checkpoints import (
    ENCODER_FORMAT, FORMAT_VERSION, POLICY_FORMAT, atomic_save, save_encoder, save_policy,
)
from cody_tools.config import make_config
from cody_tools.metrics import MetricAccumulator

pytestmark = pytest.mark.usefixtures("one_thread")
SMALL = TINY_NETS
OBS_SHAPE = (9, 84, 84)


@pytest.fixture(scope="module")
def agent() -> Agent:
    torch.manual_seed(0)
    return Agent(make_config("paper", method="cody", **SMALL), OBS_SHAPE, 2)


@pytest.fixture(scope="module")
def meta(agent) -> dict:
    return {"task": "cartpole-swingup", "method": "cody", "env_step": 100, "config": agent.cfg.to_dict()}


@pytest.fixture(scope="module")
def files(agent, meta, tmp_path_factory) -> dict[str, pathlib.Path]:
    folder = tmp_path_factory.mktemp("ckpt")
    dyn = agent.aux.dynamics
    extras = {"transition": dyn.transition.state_dict(), "action_encoder": dyn.action_encoder.state_dict()}
    save_encoder(folder / "encoder.pt", agent.encoder, meta, extras)
    save_policy(folder / "policy.pt", agent.encoder, agent.actor, meta)
    return {"encoder": folder / "encoder.pt", "policy": folder / "policy.pt"}


def pixels(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, *OBS_SHAPE), dtype=np.uint8)


def reference_latents(agent: Agent, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return agent.encoder(torch.as_tensor(obs)).numpy()


# encoder.pt --------------------------------------------------------------------------------------
def test_load_encoder_meta_and_eval_mode(files, meta):
    loaded = cody_tools.load_encoder(files["encoder"])
    assert not loaded.encoder.training
    m = loaded.meta
    assert m["format"] == ENCODER_FORMAT and m["format_version"] == FORMAT_VERSION
    assert (m["task"], m["method"], m["env_step"]) == ("cartpole-swingup", "cody", 100)
    assert m["obs_shape"] == [9, 84, 84] and m["latent_dim"] == 16
    assert m["config"] == meta["config"]
    assert m["extras"] == ["action_encoder", "transition"]


def test_encode_equals_agent_encoder_with_batching(files, agent):
    loaded = cody_tools.load_encoder(files["encoder"])
    obs = pixels(5)
    out = loaded.encode(obs, batch_size=2)  # 3 chunks: 2, 2, 1
    assert out.dtype == np.float32 and out.shape == (5, 16)
    np.testing.assert_allclose(out, reference_latents(agent, obs), rtol=TINY_TOL, atol=TINY_TOL)
    np.testing.assert_allclose(loaded.encode(obs), out, rtol=TINY_TOL, atol=TINY_TOL)  # other batches


def test_encode_accepts_torch_tensor(files, agent):
    loaded = cody_tools.load_encoder(files["encoder"])
    obs = pixels(3, seed=1)
    out = loaded.encode(torch.from_numpy(obs))
    assert isinstance(out, np.ndarray) and out.dtype == np.float32
    np.testing.assert_allclose(out, reference_latents(agent, obs), rtol=TINY_TOL, atol=TINY_TOL)


@pytest.mark.parametrize("shape", [(9, 84, 84), (2, 3, 84, 84), (2, 9, 64, 64), (1, 2, 9, 84, 84)])
def test_encode_rejects_wrong_shape(files, shape):
    loaded = cody_tools.load_encoder(files["encoder"])
    with pytest.raises(ValueError, match=r"expected observations of shape \(N, 9, 84, 84\)") as err:
        loaded.encode(np.zeros(shape, dtype=np.uint8))
    assert str(tuple(shape)) in str(err.value)


def test_state_encoder_round_trip(tmp_path):
    torch.manual_seed(0)
    state_agent = Agent(make_config("paper", method="state-sac", **SMALL), (5,), 2)
    save_encoder(tmp_path / "encoder.pt", state_agent.encoder, {"method": "state-sac"})
    loaded = cody_tools.load_encoder(tmp_path / "encoder.pt")
    obs = np.random.default_rng(0).normal(size=(4, 5)).astype(np.float32)
    np.testing.assert_array_equal(loaded.encode(obs), obs)
    assert loaded.meta["latent_dim"] == 5 and loaded.meta["extras"] == []


# policy.pt ----------------------------------------------------------------------------------------
def test_load_policy_acts_like_agent(files, agent):
    policy = cody_tools.load_policy(files["policy"])
    assert policy.meta["format"] == POLICY_FORMAT and policy.meta["action_dim"] == 2
    assert not policy.encoder.training and not policy.actor.training
    for obs in pixels(3, seed=2):
        np.testing.assert_allclose(policy.act(obs), agent.act(obs, deterministic=True), rtol=ACT_TOL, atol=ACT_TOL)


# refusals -------------------------------------------------------------------------------------------
class _Payload:
    """Unpickling this would create ``marker``."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def _refused(path: pathlib.Path, loader=cody_tools.load_encoder) -> cody_tools.CheckpointError:
    with pytest.raises(cody_tools.CheckpointError) as err:
        loader(path)
    assert isinstance(err.value, ValueError)
    assert str(path) in str(err.value), "the message should name the file"
    return err.value


def test_refuses_missing_file(tmp_path):
    _refused(tmp_path / "nope.pt")
    _refused(tmp_path / "nope.pt", cody_tools.load_policy)


def test_refuses_bare_state_dict(tmp_path, agent):
    path = tmp_path / "bare.pt"
    torch.save(agent.encoder.state_dict(), path)
    assert "not a cody_tools checkpoint" in str(_refused(path))


def test_refuses_newer_format_version(tmp_path, files):
    data = torch.load(files["encoder"], weights_only=True)
    data["format_version"] = FORMAT_VERSION + 1
    path = tmp_path / "future.pt"
    torch.save(data, path)
    assert f"format version {FORMAT_VERSION + 1}" in str(_refused(path))


def test_refuses_wrong_format(files):
    msg = str(_refused(files["policy"], cody_tools.load_encoder))
    assert POLICY_FORMAT in msg and ENCODER_FORMAT in msg
    _refused(files["encoder"], cody_tools.load_policy)


@pytest.mark.parametrize("kind", ["text", "random", "truncated"])
def test_refuses_damaged_or_foreign_files_in_its_own_words(tmp_path, files, kind):
    path = tmp_path / f"{kind}.pt"
    if kind == "text":
        path.write_text("not a torch file\n")
    elif kind == "random":
        path.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    else:
        path.write_bytes(files["encoder"].read_bytes()[:4000])
    msg = str(_refused(path))
    assert "not a cody_tools checkpoint, or a damaged one" in msg
    assert "Please file an issue" not in msg and "miniz" not in msg and "\n" not in msg


def test_refuses_pickled_object_without_running_it(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"format": ENCODER_FORMAT, "format_version": FORMAT_VERSION, "x": _Payload(marker)}, path)
    assert not marker.exists()
    assert "holds pickled Python objects" in str(_refused(path))
    _refused(path, cody_tools.load_policy)
    assert not marker.exists(), "the payload ran during loading"


def test_payload_is_live_under_an_unsafe_load(tmp_path):
    # proves the previous test's file really would execute code if unpickled
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"x": _Payload(marker)}, path)
    torch.load(path, weights_only=False)
    assert marker.exists()


# atomic writes --------------------------------------------------------------------------------------
def test_atomic_save_leaves_only_the_file(tmp_path):
    path = tmp_path / "sub" / "state.pt"
    atomic_save({"a": torch.arange(3)}, path)
    atomic_save({"a": torch.arange(4)}, path)  # overwrite
    assert sorted(p.name for p in path.parent.iterdir()) == ["state.pt"]
    assert torch.equal(torch.load(path, weights_only=True)["a"], torch.arange(4))


def test_failed_atomic_save_keeps_previous_file(tmp_path):
    path = tmp_path / "state.pt"
    atomic_save({"a": torch.arange(3)}, path)
    with pytest.raises(Exception):
        atomic_save({"a": lambda: None}, path)  # a lambda cannot be pickled
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.pt"]
    assert torch.equal(torch.load(path, weights_only=True)["a"], torch.arange(3))


# metrics ---------------------------------------------------------------------------------------------
def test_metric_means_equal_numpy_means():
    acc = MetricAccumulator()
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=7), rng.normal(size=3)
    for i, v in enumerate(a):
        acc.add({"losses/a": torch.tensor(v)} | ({"losses/b": torch.tensor(b[i])} if i < 3 else {}), step=i)
    out = acc.summary()
    assert out["losses/a"] == pytest.approx(a.mean(), rel=1e-6)
    assert out["losses/b"] == pytest.approx(b.mean(), rel=1e-6)
    assert acc.summary() == {}, "summary resets"


def test_nan_reported_with_its_step_and_name():
    acc = MetricAccumulator()
    for step in (10, 20, 30):
        acc.add({"losses/critic": torch.tensor(1.0), "losses/tmi": torch.tensor(2.0)}, step=step)
    acc.check_finite()  # all finite so far
    acc.add({"losses/critic": torch.tensor(1.0), "losses/tmi": torch.tensor(float("nan"))}, step=40)
    acc.add({"losses/critic": torch.tensor(float("inf")), "losses/tmi": torch.tensor(float("nan"))}, step=50)
    with pytest.raises(cody_tools.NonFiniteLossError) as err:
        acc.check_finite()
    assert err.value.step == 40 and err.value.loss == "losses/tmi"
    assert "40" in str(err.value) and "losses/tmi" in str(err.value)
    with pytest.raises(cody_tools.NonFiniteLossError):
        acc.summary()
