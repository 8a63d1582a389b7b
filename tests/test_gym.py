"""cody_tools.gym: the tasks as Gymnasium envs, and the encoded-observation wrapper."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

gymnasium = pytest.importorskip("gymnasium")

import cody_tools.gym as cg  # noqa: E402  (registers the ids)
from cody_cli.main import app  # noqa: E402
from cody_tools import load_encoder  # noqa: E402
from cody_tools.envs import TASKS, make_env  # noqa: E402
from cody_tools.errors import CheckpointError, UnknownTaskError, UsageError  # noqa: E402
from cody_tools.external import export_encoder, load_external  # noqa: E402
from helpers import CODY_TOL, f32_tol, one_line_error  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "checkpoints" / "cartpole-balance-cody"
WALKER = ROOT / "checkpoints" / "walker-walk-cody"
SWINGUP = "cody/cartpole-swingup-v0"
runner = CliRunner()
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def shipped():
    return load_encoder(SHIPPED / "encoder.pt")


class RawObservations(gymnasium.Wrapper):
    """Keeps a copy of every observation the env below it returns (what the encoder was given)."""

    def __init__(self, env):
        super().__init__(env)
        self.seen: list[np.ndarray] = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.seen.append(obs.copy())
        return obs, info

    def step(self, action):
        obs, *rest = self.env.step(action)
        self.seen.append(obs.copy())
        return (obs, *rest)


# ---- the environments ------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_task_is_registered_with_the_registry_defaults(name):
    spec = TASKS[name]
    gid = cg.env_id(name)
    assert gid == f"cody/{name}-v0" and gid in gymnasium.registry and gid in cg.registered_ids()
    env = gymnasium.make(gid)
    try:
        base = env.unwrapped
        assert isinstance(base, cg.CodyEnv) and base.task == spec
        assert base.action_repeat == spec.action_repeat and base.frame_stack == 3 and base.camera_id == 0
        assert env.observation_space == gymnasium.spaces.Box(0, 255, (9, 84, 84), np.uint8)
        assert env.action_space.dtype == np.float32 and np.all(env.action_space.low == -1)
        assert env.metadata["render_fps"] > 0
    finally:
        env.close()


def test_check_env_passes_without_a_warning():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(SWINGUP, render_mode="rgb_array", episode_length=160)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # any Gymnasium complaint fails the test
            check_env(env.unwrapped)
    finally:
        env.close()


@pytest.mark.parametrize("options", [{}, {"frame_stack": 2, "image_size": 64, "action_repeat": 4}])
def test_same_observations_and_rewards_as_the_toolkit_env(options):
    seed, length, steps = 7, 32, 7  # two episodes: the unseeded second reset continues the seeded stream
    gym_env = gymnasium.make(SWINGUP, episode_length=length, **options)
    own = make_env("cartpole-swingup", seed=seed, episode_length=length, **options)
    rng = np.random.default_rng(0)
    try:
        obs, _ = gym_env.reset(seed=seed)
        step = own.reset()
        assert obs.shape == own.obs_shape == gym_env.observation_space.shape
        for i in range(steps):
            np.testing.assert_array_equal(obs, step.obs)
            if step.last:
                obs, _ = gym_env.reset()
                step = own.reset()
                continue
            action = rng.uniform(-1, 1, (1,)).astype(np.float32)
            obs, reward, terminated, truncated, info = gym_env.step(action)
            step = own.step(action)
            assert reward == step.reward and truncated == step.last and terminated is False
            np.testing.assert_array_equal(info["qpos"], step.qpos)
        np.testing.assert_array_equal(obs, step.obs)
        assert i == steps - 1
    finally:
        gym_env.close()
        own.close()


def test_time_limit_is_truncation_and_render_returns_frames():
    env = gymnasium.make(SWINGUP, episode_length=16, render_mode="rgb_array", render_size=96)
    try:
        env.reset(seed=1)
        _, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        assert (terminated, truncated) == (False, False)
        _, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))  # 16 simulator steps / 8 per step
        assert (terminated, truncated) == (False, True)
        frame = env.render()
        assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8 and frame.std() > 0
        assert env.metadata["render_fps"] == pytest.approx(12.5)  # cartpole: 0.01 s per simulator step, 8 per step
    finally:
        env.close()


def test_unknown_ids_and_bad_options_are_one_line_errors():
    with pytest.raises(UnknownTaskError) as exc:
        cg.make("cody/cartpole-swingupp-v0")
    message = str(exc.value)
    assert "\n" not in message and "did you mean 'cody/cartpole-swingup-v0'" in message
    assert all(gid in message for gid in cg.registered_ids())
    for bad in ("nope", "cody/cartpole-swingup-v3", "other/cartpole-swingup-v0"):
        with pytest.raises(UnknownTaskError, match="registered: cody/ball_in_cup-catch-v0"):
            cg.task_of(bad)
    assert cg.task_of("cartpole-swingup") == cg.task_of(SWINGUP) == TASKS["cartpole-swingup"]
    with pytest.raises(UnknownTaskError, match="known tasks"):
        cg.CodyEnv("nope")
    with pytest.raises(UsageError, match="frame_stack must be an integer >= 1, got 0"):
        gymnasium.make(SWINGUP, frame_stack=0)
    with pytest.raises(UsageError, match="unknown render_mode 'human'"):
        cg.CodyEnv("cartpole-swingup", render_mode="human")


def test_import_cody_tools_does_not_import_gymnasium():
    code = ("import sys, cody_tools, cody_tools.envs, cody_tools.gym_check; "
            "print('gymnasium' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ---- the encoded-observation wrapper ------------------------------------------------------

def test_encoded_observations_equal_encode_of_the_raw_observations(shipped):
    raw = RawObservations(gymnasium.make(SWINGUP, episode_length=32))
    env = cg.EncodedObservation(raw, shipped)
    try:
        assert env.observation_space == gymnasium.spaces.Box(-np.inf, np.inf, (50,), np.float32)
        latents = [env.reset(seed=2)[0]]
        env.action_space.seed(0)
        for _ in range(5):  # past the end of the first episode: the unseeded reset below
            obs, _, _, truncated, _ = env.step(env.action_space.sample())
            latents.append(obs)
            if truncated:
                latents.append(env.reset()[0])
        assert all(z.shape == (50,) and z.dtype == np.float32 for z in latents)
        for z, pixels in zip(latents, raw.seen, strict=True):
            np.testing.assert_array_equal(z, shipped.encode(pixels[None])[0])
        # one batch against one at a time: float32 sums in another order
        np.testing.assert_allclose(np.stack(latents), shipped.encode(np.stack(raw.seen)), rtol=0, atol=CODY_TOL)
        assert not np.allclose(latents[0], latents[3])
    finally:
        env.close()


def test_vector_envs_are_encoded_in_one_batch(shipped):
    def vec():
        return gymnasium.make_vec(SWINGUP, num_envs=2, vectorization_mode="sync", episode_length=16)

    raw, encoded = vec(), cg.EncodedObservation(vec(), SHIPPED)
    try:
        assert isinstance(encoded, cg.EncodedVectorObservation)
        assert encoded.single_observation_space.shape == (50,) and encoded.observation_space.shape == (2, 50)
        pixels, _ = raw.reset(seed=4)
        latents, _ = encoded.reset(seed=4)
        rng = np.random.default_rng(1)
        for _ in range(3):  # the third step resets both sub-envs (Gymnasium's next-step autoreset)
            np.testing.assert_array_equal(latents, encoded.encoder.encode(pixels))
            assert latents.shape == (2, 50) and latents.dtype == np.float32
            actions = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
            pixels, rewards, _, truncated, _ = raw.step(actions)
            latents, enc_rewards, _, enc_truncated, _ = encoded.step(actions)
            np.testing.assert_array_equal(rewards, enc_rewards)
            np.testing.assert_array_equal(truncated, enc_truncated)
        np.testing.assert_array_equal(latents, shipped.encode(pixels))
    finally:
        raw.close()
        encoded.close()


def test_the_encoder_stays_frozen(shipped):
    before = {k: v.clone() for k, v in shipped.encoder.state_dict().items()}
    env = cg.EncodedObservation(gymnasium.make(SWINGUP, episode_length=16), shipped)
    try:
        obs, _ = env.reset(seed=0)
        env.step(env.action_space.sample())
        assert not shipped.encoder.training
        for k, v in shipped.encoder.state_dict().items():
            assert torch.equal(v, before[k]), k
    finally:
        env.close()


def test_encoders_that_do_not_fit_are_refused_in_one_line(shipped, state_run):
    cases = [
        (dict(frame_stack=2), SHIPPED, "(9, 84, 84) (3 frames of 84x84 px), the env gives (6, 84, 84)"),
        (dict(image_size=64), SHIPPED, "(9, 84, 84) (3 frames of 84x84 px), the env gives (9, 64, 64)"),
        (dict(camera_id=1), SHIPPED, "camera 0, the env renders camera 1"),
        ({}, WALKER, "trained on walker-walk, the env runs cartpole-swingup: another domain"),
        ({}, state_run, "state-sac checkpoint: it encodes state vectors, not pixels"),
    ]
    for options, encoder, needle in cases:
        env = gymnasium.make(SWINGUP, **options)
        try:
            with pytest.raises(UsageError) as exc:
                cg.EncodedObservation(env, encoder)
            assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)
        finally:
            env.close()
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        cg.make(SWINGUP, encoder=ROOT / "checkpoints" / "no-such-run")
    with pytest.raises(UsageError, match="must be a loaded encoder"):
        cg.make(SWINGUP, encoder=42)
    # another cartpole task is the same scene (transfer); another domain only when asked for
    env = cg.make("cody/cartpole-balance-v0", encoder=shipped)
    env.close()
    env = cg.make(SWINGUP, encoder=WALKER, allow_cross_domain=True)
    assert env.observation_space.shape == (50,)
    env.close()


class FakePixelEnv(gymnasium.Env):
    """Not a cody env: it does not say its task, so only shapes can be checked."""

    observation_space = gymnasium.spaces.Box(0, 255, (9, 84, 84), np.uint8)
    action_space = gymnasium.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}


def test_an_env_of_another_kind_is_checked_on_shapes_with_a_warning(shipped):
    with pytest.warns(UserWarning, match="only the observation shape"):
        env = cg.EncodedObservation(FakePixelEnv(), shipped)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (50,)
    twin = copy.deepcopy(env)  # copy and pickle build the wrapper with cls.__new__(cls)
    np.testing.assert_array_equal(twin.observation(np.zeros((9, 84, 84), np.uint8)),
                                  shipped.encode(np.zeros((1, 9, 84, 84), np.uint8))[0])
    state_env = FakePixelEnv()
    state_env.observation_space = gymnasium.spaces.Box(-1, 1, (5,), np.float32)
    with pytest.raises(UsageError, match=r"uint8 pixel observations of shape \(9, 84, 84\); the env's "
                                         r"observation space is Box\(-1.0, 1.0, \(5,\), float32\)"):
        cg.EncodedObservation(state_env, shipped)


class TwoFrameEncoder(nn.Module):
    """Another codebase's encoder: 2 frames at 48 px, float inputs in 0..1, latent 12."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(6, 8, 5, stride=4)
        self.head = nn.Linear(8 * 11 * 11, 12)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.head(torch.relu(self.conv(obs - 0.5)).flatten(1)))


def test_external_encoders_are_adapted_and_checked(tmp_path):
    torch.manual_seed(0)
    meta = dict(name="two-frame", task="cartpole-balance", frame_stack=2, image_size=48, latent_dim=12,
                input="float01", source="tests/test_gym.py")
    sidecar = export_encoder(TwoFrameEncoder(), torch.rand(3, 6, 48, 48), meta, tmp_path / "two.pt")
    external = load_external(sidecar)
    raw = RawObservations(gymnasium.make(SWINGUP, episode_length=24))
    env = cg.EncodedObservation(raw, external)  # 3 frames of 84 px in, the newest 2 resized to 48 out
    try:
        assert env.observation_space.shape == (12,)
        latents = [env.reset(seed=5)[0]] + [env.step(np.ones(1, np.float32))[0] for _ in range(2)]
        for z, pixels in zip(latents, raw.seen, strict=True):
            np.testing.assert_array_equal(z, external.encode(pixels[None])[0])
        np.testing.assert_allclose(np.stack(latents), external.encode(np.stack(raw.seen)), rtol=0,
                                   atol=f32_tol(8 * 11 * 11, layers=2))  # TwoFrameEncoder's sums
    finally:
        env.close()
    one_frame = gymnasium.make(SWINGUP, frame_stack=1)
    with pytest.raises(UsageError, match=r"\(6, 48, 48\) \(2 frames of 48x48 px\), the env gives \(3, 84, 84\)"):
        cg.EncodedObservation(one_frame, sidecar)
    one_frame.close()


# ---- cody gym -----------------------------------------------------------------------------

def test_cody_gym_lists_checks_and_steps():
    result = runner.invoke(app, ["gym"])
    assert result.exit_code == 0 and all(gid in result.output for gid in cg.registered_ids())
    result = runner.invoke(app, ["gym", SWINGUP, "--encoder", str(SHIPPED), "--steps", "3", "--check",
                                 "--episode-length", "160"])
    assert result.exit_code == 0, result.output
    assert "check_env         passed\n" in result.output
    assert "Box(-inf, inf, (50,), float32)" in result.output and "shape (50,), dtype float32" in result.output


def test_cody_gym_errors_exit_2_in_one_line(tmp_path):
    one_line_error(runner.invoke(app, ["gym", "cody/nope-v0"]), "unknown environment id 'cody/nope-v0'",
                   "registered: cody/ball_in_cup-catch-v0", "cody/cheetah-run-v0")
    one_line_error(runner.invoke(app, ["gym", SWINGUP, "--encoder", str(SHIPPED), "--image-size", "64"]),
                   "(9, 84, 84)", "(9, 64, 64)")
    one_line_error(runner.invoke(app, ["gym", SWINGUP, "--encoder", str(tmp_path)]), "no such checkpoint file")
    one_line_error(runner.invoke(app, ["gym", SWINGUP, "--frame-stack", "0"]), "--frame-stack must be from 1 to 16, got 0")
    one_line_error(runner.invoke(app, ["gym", "--encoder", str(SHIPPED)]), "--encoder needs an env id")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_latents_are_computed_on_the_device_the_encoder_sits_on(shipped):
    on_gpu = load_encoder(SHIPPED / "encoder.pt", device="cuda")
    raw = RawObservations(gymnasium.make(SWINGUP, episode_length=16))
    env = cg.EncodedObservation(raw, on_gpu)
    try:
        z, _ = env.reset(seed=0)
        assert next(env.encoder.encoder.parameters()).device.type == "cuda" and isinstance(z, np.ndarray)
        np.testing.assert_allclose(z, shipped.encode(raw.seen[0][None])[0], rtol=0, atol=CODY_TOL)  # GPU vs CPU kernels
    finally:
        env.close()
