"""The SAC pieces, each pinned against a hand computation through the agent's update."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from helpers import TINY_NETS, TINY_TOL, tiny_config  # TINY_TOL: float32 sums of the tiny nets

from cody_tools.agent import Agent
from cody_tools.config import make_config
from cody_tools.replay import Batch

pytestmark = pytest.mark.usefixtures("one_thread")
ACTION_DIM, BATCH, STATE = 3, 16, 5


def make_agent(method: str = "state-sac", **overrides) -> Agent:
    torch.manual_seed(0)
    shape = (STATE,) if method == "state-sac" else (9, 84, 84)
    return Agent(make_config("paper", method=method, **TINY_NETS, **overrides), shape, ACTION_DIM)


def state_batch(seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    discount = (torch.rand(BATCH, 1, generator=g) > 0.3).float()  # some terminal transitions
    return Batch(torch.randn(BATCH, STATE, generator=g), torch.rand(BATCH, ACTION_DIM, generator=g) * 2 - 1,
                 torch.rand(BATCH, 1, generator=g), discount, torch.randn(BATCH, STATE, generator=g))


def perturb(module: torch.nn.Module, seed: int, scale: float = 0.3) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))


def test_initial_temperature_and_target_entropy():
    agent = make_agent()
    assert agent.alpha.item() == pytest.approx(0.1)
    assert agent.target_entropy == -ACTION_DIM


def test_bellman_target_uses_min_of_target_qs_entropy_and_discount():
    agent = make_agent()
    perturb(agent.critic_target, 1)  # so that the two target Qs and the online Qs all differ
    ref = copy.deepcopy(agent)
    batch = state_batch()
    torch.manual_seed(11)
    metrics = agent.update(batch)
    # by hand: y = r + gamma * d * (min(Q1', Q2')(s', a') - alpha log pi(a'|s')), a' ~ pi(.|s')
    torch.manual_seed(11)
    with torch.no_grad():
        _, a_next, logp_next = ref.actor(batch.next_obs)
        tq1, tq2 = ref.critic_target(batch.next_obs, a_next)
        y = batch.reward + 0.99 * batch.discount * (torch.minimum(tq1, tq2) - 0.1 * logp_next)
        q1, q2 = ref.critic(batch.obs, batch.action)
        expected = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
    torch.testing.assert_close(metrics["losses/critic"], expected, rtol=TINY_TOL, atol=TINY_TOL)


def test_next_action_in_the_target_comes_from_the_target_encoder_and_online_actor():
    agent = make_agent("pixel-sac")  # no augmentation: the target sees next_obs itself
    perturb(agent.encoder_target, 2, 0.05)
    ref = copy.deepcopy(agent)
    g = torch.Generator().manual_seed(3)
    frames = lambda: torch.randint(0, 256, (BATCH, 9, 84, 84), dtype=torch.uint8, generator=g)  # noqa: E731
    batch = Batch(frames(), torch.rand(BATCH, ACTION_DIM, generator=g) * 2 - 1, torch.rand(BATCH, 1, generator=g),
                  torch.ones(BATCH, 1), frames())
    torch.manual_seed(4)
    metrics = agent.update(batch)
    torch.manual_seed(4)
    with torch.no_grad():
        z_next = ref.encoder_target(batch.next_obs)
        _, a_next, logp_next = ref.actor(z_next)
        y = batch.reward + 0.99 * (torch.minimum(*ref.critic_target(z_next, a_next)) - 0.1 * logp_next)
        q1, q2 = ref.critic(ref.encoder(batch.obs), batch.action)
        expected = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
        # the online encoder's view of s' would give another loss: the test can tell them apart
        z_wrong = ref.encoder(batch.next_obs)
        torch.manual_seed(4)
        _, a_w, logp_w = ref.actor(z_wrong)
        y_w = batch.reward + 0.99 * (torch.minimum(*ref.critic_target(z_wrong, a_w)) - 0.1 * logp_w)
        wrong = ((q1 - y_w) ** 2).mean() + ((q2 - y_w) ** 2).mean()
    torch.testing.assert_close(metrics["losses/critic"], expected, rtol=TINY_TOL, atol=TINY_TOL)
    assert not torch.allclose(wrong, expected, rtol=1e-3)


def actor_losses_by_hand(ref: Agent, batch: Batch, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(actor loss, temperature loss, log pi) of update 0 under ``seed``, with ``ref``'s critic."""
    torch.manual_seed(seed)
    with torch.no_grad():
        ref.actor(batch.next_obs)  # the target's next-action noise comes first
        _, action, logp = ref.actor(batch.obs)
        q = torch.minimum(*ref.critic(batch.obs, action))
        return (0.1 * logp - q).mean(), (0.1 * (-logp - (-ACTION_DIM))).mean(), logp


def test_actor_and_temperature_losses_after_the_critic_step():
    # critic at lr 0, so the critic the actor sees is the one before the update
    agent = make_agent(critic_lr=0.0)
    ref, batch = copy.deepcopy(agent), state_batch(1)
    torch.manual_seed(21)
    metrics = agent.update(batch)
    actor_loss, alpha_loss, logp = actor_losses_by_hand(ref, batch, 21)
    torch.testing.assert_close(metrics["losses/actor"], actor_loss, rtol=TINY_TOL, atol=TINY_TOL)
    torch.testing.assert_close(metrics["losses/alpha"], alpha_loss, rtol=TINY_TOL, atol=TINY_TOL)
    torch.testing.assert_close(metrics["train/entropy"], -logp.mean(), rtol=TINY_TOL, atol=TINY_TOL)


def test_actor_sees_the_critic_after_its_step():
    agent = make_agent(critic_lr=1e-2)
    ref, batch = copy.deepcopy(agent), state_batch(2)
    torch.manual_seed(8)
    metrics = agent.update(batch)
    before, _, _ = actor_losses_by_hand(ref, batch, 8)
    assert not torch.allclose(metrics["losses/actor"], before, rtol=1e-4)


def test_tanh_gaussian_log_prob_matches_torch_distributions():
    agent = make_agent()
    z = 0.5 * torch.randn(256, STATE, generator=torch.Generator().manual_seed(0))
    torch.manual_seed(1)
    mean, action, logp = agent.actor(z)
    mu, log_std = agent.actor.dist_params(z)
    torch.manual_seed(1)
    pre = mu + torch.randn_like(mu) * log_std.exp()
    dist = TransformedDistribution(Normal(mu, log_std.exp()), TanhTransform())
    expected = dist.log_prob(torch.tanh(pre)).sum(-1, keepdim=True)
    # the 1e-6 inside the squash correction's log bounds the difference away from |a| -> 1
    keep = (action.abs() < 0.99).all(-1)
    assert keep.float().mean() > 0.5
    torch.testing.assert_close(logp[keep], expected[keep], rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(action, torch.tanh(pre))
    torch.testing.assert_close(mean, torch.tanh(mu))
    normal_part = Normal(mu, log_std.exp()).log_prob(pre).sum(-1, keepdim=True)
    assert torch.all(logp >= normal_part - 1e-5)  # the squash only adds density
    assert math.isfinite(logp.sum().item())


def test_init_steps_count_environment_steps(monkeypatch, tmp_path):
    from cody_tools.train import train

    calls = []
    real = Agent.update
    monkeypatch.setattr(Agent, "update", lambda self, b: (calls.append(1), real(self, b))[1])
    # cartpole, action repeat 8: 160 env steps are 20 agent steps; random until env step 40
    train(tiny_config("pixel-sac", steps=160, init_steps=40, tensorboard=False), tmp_path / "run")
    assert len(calls) == 16  # agent steps ending at env steps 40, 48, ..., 160
