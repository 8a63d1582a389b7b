"""Frozen-encoder training on cached latents: the same update, without the encoder passes."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from helpers import TINY_NETS, TINY_TOL, Interrupt, assert_lockstep_updates, interrupt_at, tiny_config

from cody_tools.agent import Agent
from cody_tools.checkpoints import load_snapshot
from cody_tools.config import make_config
from cody_tools.replay import Batch, ReplayBuffer
from cody_tools.train import train

pytestmark = pytest.mark.usefixtures("one_thread")


def frozen_agent(**overrides) -> Agent:
    torch.manual_seed(0)
    cfg = make_config("paper", **{"method": "pixel-sac", "freeze_encoder": True, **TINY_NETS, **overrides})
    return Agent(cfg, (9, 84, 84), 2)


def test_cached_latent_update_equals_a_re_encoding_update():
    a = frozen_agent()
    b = copy.deepcopy(a)
    assert a.caches_latents
    g = torch.Generator().manual_seed(1)
    obs, nxt = (torch.randint(0, 256, (16, 9, 84, 84), dtype=torch.uint8, generator=g) for _ in range(2))
    action, reward = torch.rand(16, 2, generator=g) * 2 - 1, torch.rand(16, 1, generator=g)
    frames = Batch(obs, action, reward, torch.ones(16, 1), nxt)
    with torch.no_grad():
        latents = Batch(a.encoder(obs), action, reward, torch.ones(16, 1), a.encoder(nxt), latent=True)
    encoder = {k: v.clone() for k, v in a.encoder.state_dict().items()}
    # update 0 steps the actor too, update 1 does not
    assert_lockstep_updates(a, frames, b, latents, seeds=(10, 11, 12), rtol=TINY_TOL, atol=TINY_TOL)
    for name in ("critic", "actor"):
        for (k, pa), pb in zip(getattr(a, name).named_parameters(), getattr(b, name).parameters()):
            torch.testing.assert_close(pb, pa, rtol=TINY_TOL, atol=TINY_TOL, msg=f"{name}.{k}")
    assert all(torch.equal(encoder[k], v) for k, v in a.encoder.state_dict().items())
    assert all(torch.equal(encoder[k], v) for k, v in b.encoder.state_dict().items())


def test_only_a_frozen_unaugmented_encoder_takes_latent_batches():
    assert not frozen_agent(method="rad").caches_latents
    learning = Agent(make_config("paper", method="pixel-sac", **TINY_NETS), (9, 84, 84), 2)
    assert not learning.caches_latents
    z = torch.zeros(4, 16)
    with pytest.raises(ValueError, match="frozen, unaugmented encoder"):
        learning.update(Batch(z, torch.zeros(4, 2), torch.zeros(4, 1), torch.ones(4, 1), z, latent=True))


def test_replay_returns_the_latents_of_obs_and_next_obs():
    buf = ReplayBuffer(50, (3, 8, 8), np.uint8, 1, 3, seed=0, latent_dim=2)
    item = np.zeros((3, 8, 8), np.uint8)
    n = 0
    for ep in range(4):  # latent of item n = (n, episode)
        buf.start_episode(item, np.array([n, ep], np.float32))
        n += 1
        for _ in range(9):
            buf.add(np.zeros(1, np.float32), 0.0, 1.0, item, np.array([n, ep], np.float32))
            n += 1
    batch = buf.sample(500)
    assert batch.latent and batch.obs.shape == (500, 2) and batch.obs.dtype == torch.float32
    # next obs is the item after obs, in the same episode
    torch.testing.assert_close(batch.next_obs[:, 0], batch.obs[:, 0] + 1)
    torch.testing.assert_close(batch.next_obs[:, 1], batch.obs[:, 1])
    with pytest.raises(ValueError, match="latent"):
        buf.add(np.zeros(1, np.float32), 0.0, 1.0, item)  # a latent buffer needs a latent


def test_frozen_transfer_run_caches_latents_and_resumes_with_them(smoke_run, tmp_path, monkeypatch):
    seen = []
    real = Agent.update
    monkeypatch.setattr(Agent, "update", lambda self, batch: (seen.append(batch.latent), real(self, batch))[1])
    cfg = tiny_config("pixel-sac", steps=160, encoder_init=str(smoke_run / "encoder.pt"), freeze_encoder=True,
                      tensorboard=False)
    run = tmp_path / "frozen"
    with pytest.raises(Interrupt):
        train(cfg, run, callback=interrupt_at(120))
    assert seen and all(seen), "every update trained on cached latents"
    replay = load_snapshot(run / "snapshot.pt")["replay"]
    # the latents go with the frames: in the episode files and the open episode's arrays
    assert replay["latents"] and len(replay["current"]["latent"]) == replay["n"] - replay["current_first"]
    result = train(tiny_config("pixel-sac", steps=240, encoder_init=str(smoke_run / "encoder.pt"),
                               freeze_encoder=True, tensorboard=False), run, resume=True)
    assert result.env_step == 240 and all(seen)
