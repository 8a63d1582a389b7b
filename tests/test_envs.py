import io

import numpy as np
import pytest
import torch

from cody_tools.envs import ALIASES, TASKS, TaskSpec, UnknownTaskError, get_task, make_env, task_names

AGENT_STEPS = 4  # per episode in the short-episode tests


@pytest.fixture(scope="module")
def cartpole():
    env = make_env("cartpole-swingup", seed=0, episode_length=8 * AGENT_STEPS)
    yield env
    env.close()


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_task_runs_short_pixel_episode(name):
    spec = TASKS[name]
    env = make_env(name, seed=1, episode_length=AGENT_STEPS * spec.action_repeat)
    try:
        assert env.spec == spec and env.action_repeat == spec.action_repeat
        assert env.obs_shape == (9, 84, 84) and env.item_shape == (3, 84, 84)
        assert env.item_dtype is np.uint8 and env.frame_stack == 3
        assert env.action_low.shape == env.action_high.shape == (env.action_dim,)
        assert np.all(env.action_low == -1) and np.all(env.action_high == 1)

        step = env.reset()
        assert step.reward == 0.0 and step.step == 0 and not step.last
        rng = np.random.default_rng(0)
        for i in range(1, AGENT_STEPS + 1):
            assert step.obs.shape == (9, 84, 84) and step.obs.dtype == np.uint8
            assert step.qpos.shape == (env.physics.model.nq,) and step.qpos.dtype == np.float64
            assert step.qvel.shape == (env.physics.model.nv,)
            step = env.step(rng.uniform(-1.5, 1.5, env.action_dim))  # clipped to bounds
            assert np.isfinite(step.reward) and 0.0 <= step.reward <= env.action_repeat
            assert step.discount == 1.0 and step.step == i
            assert step.last == (i == AGENT_STEPS)
        with pytest.raises(RuntimeError):
            env.step(np.zeros(env.action_dim))
    finally:
        env.close()


def test_frame_stack_at_reset_and_after_step(cartpole):
    first = cartpole.reset()
    assert first.frame.shape == (3, 84, 84) and first.item is first.frame
    for j in range(3):
        np.testing.assert_array_equal(first.obs[3 * j : 3 * j + 3], first.frame)
    nxt = cartpole.step(np.ones(cartpole.action_dim))
    np.testing.assert_array_equal(nxt.obs[-3:], nxt.frame)
    np.testing.assert_array_equal(nxt.obs[3:6], first.frame)
    np.testing.assert_array_equal(nxt.obs[0:3], first.frame)
    assert not np.array_equal(nxt.frame, first.frame)  # the cart moved


def test_random_state_roundtrip_reproduces_reset(cartpole):
    f = io.BytesIO()
    torch.save(cartpole.random_state(), f)
    expected = cartpole.reset()
    f.seek(0)
    state = torch.load(f, weights_only=True)
    cartpole.set_random_state(state)
    again = cartpole.reset()
    np.testing.assert_array_equal(again.obs, expected.obs)
    np.testing.assert_array_equal(again.qpos, expected.qpos)
    assert not np.array_equal(cartpole.reset().qpos, expected.qpos)  # RNG moves on


def test_state_mode():
    env = make_env("walker-walk", seed=0, pixels=False, episode_length=6)
    try:
        assert env.item_dtype is np.float32 and env.frame_stack == 1
        step = env.reset()
        (dim,) = env.obs_shape
        assert env.item_shape == (dim,)
        assert step.obs.dtype == np.float32 and step.obs.shape == (dim,) and step.frame is None
        np.testing.assert_array_equal(step.item, step.obs)
        first = step.obs
        for _ in range(3):
            step = env.step(np.zeros(env.action_dim))
            assert step.obs.shape == (dim,) and step.obs.dtype == np.float32
        assert step.last  # 3 agent steps x 2 repeats = 6 env steps
        twin = make_env("walker-walk", seed=0, pixels=False)
        np.testing.assert_array_equal(twin.reset().obs, first)  # same seed, same start
        twin.close()
    finally:
        env.close()


def test_episode_length_not_multiple_of_repeat_stops_at_limit():
    env = make_env("cartpole-balance", seed=0, pixels=False, episode_length=10)
    try:
        env.reset()
        assert not env.step(np.zeros(1)).last  # 8 env steps
        assert env.step(np.zeros(1)).last  # 2 more: the limit
    finally:
        env.close()


def test_unknown_task_message():
    with pytest.raises(UnknownTaskError) as info:
        get_task("walker-wlak")
    message = str(info.value)
    assert "\n" not in message
    assert "'walker-wlak'" in message and "did you mean 'walker-walk'?" in message
    assert message.endswith("known tasks: " + ", ".join(sorted(TASKS)))
    with pytest.raises(ValueError) as info:
        make_env("zzzz-qqqq", seed=0)
    assert "did you mean" not in str(info.value) and "cheetah-run" in str(info.value)


def test_alias_and_registry():
    assert get_task("ball-in-cup-catch") is TASKS["ball_in_cup-catch"]
    assert all(alias_target in TASKS for alias_target in ALIASES.values())
    spec = TASKS["ball_in_cup-catch"]
    fields = (spec.domain, spec.task, spec.action_repeat, spec.batch_size)
    assert fields == ("ball_in_cup", "catch", 4, 256)
    assert TASKS["cheetah-run"].batch_size == 512
    assert isinstance(spec, TaskSpec) and len(TASKS) == 9


def test_task_names_lists_the_registry_in_order_then_the_aliases():
    names = task_names()  # what an option's error message lists, e.g. transfer's --dst
    assert names[: len(TASKS)] == sorted(TASKS) and names[len(TASKS):] == list(ALIASES)
    assert all(get_task(n) is TASKS[ALIASES.get(n, n)] for n in names)


# the paper's per-task table (SPEC: action repeat, batch); transfer tasks take their domain's
PAPER_TASKS = {"ball_in_cup-catch": (4, 256), "finger-spin": (2, 256), "reacher-easy": (4, 256),
               "cartpole-swingup": (8, 256), "walker-walk": (2, 256), "cheetah-run": (4, 512),
               "cartpole-balance": (8, 256), "walker-run": (2, 256), "walker-stand": (2, 256)}


def test_every_task_has_the_papers_action_repeat_and_batch():
    assert {n: (t.action_repeat, t.batch_size) for n, t in TASKS.items()} == PAPER_TASKS


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"frame_stack": 0}, "frame_stack"),
        ({"image_size": 8}, "image_size"),
        ({"action_repeat": 0}, "action_repeat"),
        ({"episode_length": 0}, "episode_length"),
    ],
)
def test_invalid_settings(kwargs, name):
    with pytest.raises(ValueError, match=name):
        make_env("cartpole-swingup", seed=0, **kwargs)
