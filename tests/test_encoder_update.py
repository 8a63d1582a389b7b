"""How each method steps the encoder: paper Algorithm 1 (separate), the joint approximation,
CURL's own step size, and which methods augment."""

from __future__ import annotations

import copy
import json

import pytest
import torch

from helpers import EPS32, TINY_NETS, TINY_TOL, tiny_config

# Adam's first step moves a weight by lr * g / (|g| + eps): a gradient re-computed in float32 (off
# by TINY_TOL relative at most) moves it by lr * TINY_TOL at most, plus the weight's own roundoff
STEP_TOL = 1e-3 * TINY_TOL + 4 * EPS32

from cody_tools import agent as agent_module
from cody_tools.agent import Agent
from cody_tools.config import config_from_dict, make_config
from cody_tools.methods import METHODS
from cody_tools.replay import Batch

pytestmark = pytest.mark.usefixtures("one_thread")
ACTION_DIM, BATCH = 2, 8
WITH_AUX = [m for m in METHODS if METHODS[m].objectives]


def make_agent(method: str, seed: int = 0, **overrides) -> Agent:
    torch.manual_seed(seed)
    return Agent(make_config("paper", method=method, **TINY_NETS, **overrides), (9, 84, 84), ACTION_DIM)


def make_batch(seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)

    def frames() -> torch.Tensor:
        return torch.randint(0, 256, (BATCH, 9, 84, 84), dtype=torch.uint8, generator=g)

    return Batch(frames(), torch.rand(BATCH, ACTION_DIM, generator=g) * 2 - 1,
                 torch.rand(BATCH, 1, generator=g), torch.ones(BATCH, 1), frames())


def encoder_state(agent: Agent) -> list[torch.Tensor]:
    return [p.detach().clone() for p in agent.encoder.parameters()]


def holders(agent: Agent, param: torch.nn.Parameter) -> list[str]:
    """Names of the optimisers that hold ``param``."""
    return [n for n, o in agent.optimizers.items()
            if any(p is param for g in o.param_groups for p in g["params"])]


def losses_at(agent: Agent, batch: Batch, seed: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(L_Q, L_aux) as one update with ``torch.manual_seed(seed)`` sees them (same shifts, same
    next-action noise), computed with the agent's parts outside its update."""
    torch.manual_seed(seed)
    z1, z2, z_next = agent._encode(batch)
    critic_loss, _ = agent._critic_loss(z1, z_next, batch)
    aux = agent.aux(z1, z2, z_next, batch.action)[0] if agent.aux is not None else None
    return critic_loss, aux


def adam_step(params: list[torch.Tensor], grads: tuple[torch.Tensor, ...], lr: float) -> list[torch.Tensor]:
    """One step of a fresh torch Adam (non-fused) from ``params`` along ``grads``."""
    leaves = [p.detach().clone().requires_grad_(True) for p in params]
    for leaf, g in zip(leaves, grads):
        leaf.grad = g.clone()
    torch.optim.Adam(leaves, lr=lr).step()
    return [leaf.detach() for leaf in leaves]


# which optimisers hold the encoder --------------------------------------------------------------
@pytest.mark.parametrize("method", WITH_AUX)
def test_separate_puts_encoder_in_exactly_critic_and_aux(method):
    agent = make_agent(method)
    assert agent.cfg.encoder_update == "separate"
    for p in agent.encoder.parameters():
        assert holders(agent, p) == ["critic", "aux"]
    assert agent.optimizers["critic"].param_groups[0]["lr"] == agent.cfg.critic_lr
    assert agent.optimizers["aux"].param_groups[0]["lr"] == agent.cfg.aux_lr
    others = [p for n, m in agent.online_modules().items() if n != "encoder" for p in m.parameters()
              if p.requires_grad] + [agent.log_alpha]
    for p in others:
        assert len(holders(agent, p)) == 1


@pytest.mark.parametrize("method", WITH_AUX)
def test_joint_puts_encoder_in_the_critic_optimizer_only(method):
    agent = make_agent(method, encoder_update="joint")
    for p in agent.encoder.parameters():
        assert holders(agent, p) == ["critic"]


def test_each_optimizer_steps_once_per_update_in_the_papers_order(monkeypatch):
    agent = make_agent("cody")
    calls: list[str] = []
    for name, opt in agent.optimizers.items():
        step = opt.step
        monkeypatch.setattr(opt, "step", lambda *a, _n=name, _s=step, **k: (calls.append(_n), _s(*a, **k))[1])
    monkeypatch.setattr(agent, "update_targets", lambda: calls.append("targets"))
    agent.update(make_batch())
    assert calls == ["critic", "actor", "alpha", "aux", "targets"]
    calls.clear()
    agent.update(make_batch())  # num_updates 1: no actor, no targets
    assert calls == ["critic", "aux"]


# the separate update against a plain re-computation ---------------------------------------------
def test_separate_with_critic_lr_zero_still_moves_encoder_by_the_aux_step():
    agent = make_agent("cody", critic_lr=0.0)
    before = encoder_state(agent)
    agent.update(make_batch())
    moved = max((a - b).abs().max().item() for a, b in zip(encoder_state(agent), before))
    # a first Adam step moves each element with a gradient by about lr = 1e-3
    assert moved == pytest.approx(agent.cfg.aux_lr, rel=0.01)


def test_separate_with_aux_lr_zero_is_one_adam_step_on_the_critic_gradient():
    agent = make_agent("cody", aux_lr=0.0)
    ref = copy.deepcopy(agent)
    batch = make_batch()
    torch.manual_seed(5)
    agent.update(batch)
    critic_loss, _ = losses_at(ref, batch, seed=5)
    params = list(ref.encoder.parameters())
    expected = adam_step(params, torch.autograd.grad(critic_loss, params), ref.cfg.critic_lr)
    for got, want in zip(encoder_state(agent), expected):
        torch.testing.assert_close(got, want, rtol=0, atol=STEP_TOL)
    assert any(not torch.equal(a, b.detach()) for a, b in zip(encoder_state(agent), params))


def update_and_gradients(agent: Agent, batch: Batch, seed: int):
    """Update ``agent`` once; return its encoder's parameters before, and grad L_Q, grad L_aux there."""
    ref = copy.deepcopy(agent)
    torch.manual_seed(seed)
    agent.update(batch)
    critic_loss, aux_loss = losses_at(ref, batch, seed=seed)
    params = list(ref.encoder.parameters())
    return params, torch.autograd.grad(critic_loss, params, retain_graph=True), torch.autograd.grad(aux_loss, params)


def test_separate_is_two_adam_steps_each_on_its_own_gradient():
    agent = make_agent("cody", critic_lr=1e-3, aux_lr=3e-4)
    params, g_q, g_aux = update_and_gradients(agent, make_batch(1), seed=9)
    after_critic = adam_step(params, g_q, 1e-3)
    # the auxiliary optimiser's own Adam state: its first step is lr * g / (|g| + eps) per element
    expected = adam_step(after_critic, g_aux, 3e-4)
    for got, want in zip(encoder_state(agent), expected):
        torch.testing.assert_close(got, want, rtol=0, atol=STEP_TOL)


def test_joint_is_one_adam_step_on_the_scaled_sum():
    agent = make_agent("cody", encoder_update="joint", critic_lr=1e-3, aux_lr=1e-5)
    params, g_q, g_aux = update_and_gradients(agent, make_batch(2), seed=3)
    summed = tuple(q + 1e-2 * a for q, a in zip(g_q, g_aux))
    # the gradient the update left on the encoder is the scaled sum (scale_grad in the update)
    for p, want in zip(agent.encoder.parameters(), summed):
        assert (p.grad - want).norm() <= 1e-4 * want.norm()
    for got, want in zip(encoder_state(agent), adam_step(params, summed, 1e-3)):
        torch.testing.assert_close(got, want, rtol=0, atol=STEP_TOL)


# CURL steps the encoder at its own rate --------------------------------------------------------
def test_curl_loss_alone_moves_the_encoder_at_adam_1e3():
    agent = make_agent("curl", critic_lr=0.0)
    assert agent.cfg.aux_lr == 1e-3
    before = encoder_state(agent)
    agent.update(make_batch())
    steps = torch.cat([(a - b).abs().flatten() for a, b in zip(encoder_state(agent), before)])
    moved = steps[steps > 0]
    # every element with a gradient (most: some ReLU units are dead on random frames) takes a
    # first Adam step of about lr, not 0.01 lr
    assert moved.numel() > 0.5 * steps.numel()
    assert moved.median().item() == pytest.approx(1e-3, rel=0.01)


# augmentation -----------------------------------------------------------------------------------
@pytest.mark.parametrize("method,shifts", [("pixel-sac", 0), ("rad", 2), ("curl", 3), ("cody", 3)])
def test_which_methods_augment(monkeypatch, method, shifts):
    calls = []
    real = agent_module.random_shift
    monkeypatch.setattr(agent_module, "random_shift", lambda x, pad: (calls.append(pad), real(x, pad))[1])
    agent = make_agent(method)
    agent.update(make_batch())
    assert len(calls) == shifts
    assert METHODS[method].augment == (shifts > 0)


def test_pixel_sac_trains_on_the_raw_observations():
    agent = make_agent("pixel-sac")
    batch = make_batch()
    z1, z2, z_next = agent._encode(batch)
    assert z2 is None
    torch.testing.assert_close(z1, agent.encoder(batch.obs))
    torch.testing.assert_close(z_next, agent.encoder_target(batch.next_obs))


# defaults and old configs -----------------------------------------------------------------------
@pytest.mark.parametrize("method", ["cody", "non-tem", "non-pred", "non-mv", "curl"])
def test_default_aux_rate_and_update(method):
    cfg = make_config("paper", method=method)
    assert (cfg.encoder_update, cfg.aux_lr) == ("separate", 1e-3)


def test_config_of_0_1_reads_encoder_lr_as_aux_lr():
    data = make_config("paper").to_dict()
    data["encoder_lr"] = data.pop("aux_lr") / 100
    assert config_from_dict(data).aux_lr == 1e-5
    from cody_tools.errors import UsageError
    with pytest.raises(UsageError, match="config field 'encoder_lr' is now called 'aux_lr'"):
        make_config("paper", encoder_lr=1e-5)


def test_config_without_encoder_update_loads_as_joint():
    data = make_config("paper").to_dict()
    del data["encoder_update"]
    assert config_from_dict(data).encoder_update == "joint"
    assert config_from_dict(make_config("paper").to_dict()).encoder_update == "separate"


def test_resuming_an_old_run_keeps_joint_and_says_so(tmp_path, capsys):
    from cody_tools.train import train

    run = tmp_path / "old"
    cfg = tiny_config("cody", steps=160, encoder_update="joint")
    train(cfg, run)
    saved = json.loads((run / "config.json").read_text())
    del saved["encoder_update"]  # as a config.json written before the field existed
    (run / "config.json").write_text(json.dumps(saved))
    capsys.readouterr()
    result = train(tiny_config("cody", steps=320), run, resume=True)  # the CLI default: separate
    err = capsys.readouterr().err
    assert "predates the field encoder_update" in err and "encoder_update=joint" in err
    assert result.env_step == 320
    assert json.loads((run / "config.json").read_text())["encoder_update"] == "joint"


def test_cody_train_resume_continues_an_old_run_under_its_own_defaults(tmp_path):
    from typer.testing import CliRunner

    from cody_cli.main import app
    from cody_tools.train import train

    run = tmp_path / "old"
    # as 0.1 trained: joint, rho_e 1e-5; its config.json has no encoder_update
    train(tiny_config("cody", steps=160, encoder_update="joint", aux_lr=1e-5), run)
    saved = json.loads((run / "config.json").read_text())
    del saved["encoder_update"]
    (run / "config.json").write_text(json.dumps(saved))
    result = CliRunner().invoke(app, ["train", "--run-dir", str(run), "--resume", "--steps", "320",
                                      "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "predates the field encoder_update" in result.output and "encoder_update=joint" in result.output
    assert "done: 320 env steps" in result.output
    assert json.loads((run / "config.json").read_text())["aux_lr"] == 1e-5
    clash = CliRunner().invoke(app, ["train", "--run-dir", str(run), "--resume", "--encoder-update", "separate"])
    assert clash.exit_code == 2 and "cannot resume with encoder_update='separate'" in clash.output


def test_unknown_encoder_update_is_a_usage_error():
    from cody_tools.errors import UsageError
    from cody_tools.train import resolve_task_settings

    with pytest.raises(UsageError, match="--encoder-update must be one of separate, joint, got 'both'"):
        resolve_task_settings(tiny_config("cody", encoder_update="both"))
