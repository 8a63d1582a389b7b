"""A timing reference: the CoDy update with the authors' pass structure, on this project's networks.

The authors' update runs its three parts one after another, each encoding the batch afresh:
the critic (online encoder on a shifted obs, target encoder on the shifted next obs, one
backward), the actor (the online encoder again, detached), and the auxiliary loss (online
encoder on a new shift, target encoder on a second shift and on the next obs, one backward):
3 online forwards, 3 target forwards, 2 backwards. ``AuthorsPassesUpdate`` does exactly that
with the agent's own modules and optimisers, so that ``cody bench`` can set what the pass
structure costs against ours on the same machine, in the same run. It is a benchmark only,
written for this project (none of the authors' code): it is not used to train.
"""

from __future__ import annotations

import torch

from .agent import Agent, frozen
from .augment import random_shift
from .replay import Batch

# batch-sized encoder passes per update: online forwards, target forwards, backwards
AUTHORS_PASSES = (3, 3, 2)


class AuthorsPassesUpdate:
    """Callable update of a cody ``Agent`` (``encoder_update="separate"``) in the authors' order."""

    def __init__(self, agent: Agent) -> None:
        if agent.aux is None or not agent.separate:
            raise ValueError("the reference needs a method with an auxiliary loss and separate encoder steps")
        self.agent = agent

    def __call__(self, batch: Batch) -> None:
        a = self.agent
        with a._autocast():
            self._critic(batch)
            if a.num_updates % a.cfg.actor_update_freq == 0:
                z = a.encode_online(random_shift(batch.obs, a.cfg.aug_pad)).float().detach()
                a._actor_step(z)
            self._auxiliary(batch)
            if a.num_updates % a.cfg.target_update_freq == 0:
                a.update_targets()
        a.num_updates += 1

    def _critic(self, batch: Batch) -> None:
        a, pad = self.agent, self.agent.cfg.aug_pad
        z = a.encode_online(random_shift(batch.obs, pad)).float()
        with torch.no_grad():
            z_next = a.encode_target(random_shift(batch.next_obs, pad)).float()
        loss, _ = a._critic_loss(z, z_next, batch)
        self._step("critic", loss)

    def _auxiliary(self, batch: Batch) -> None:
        a, pad = self.agent, self.agent.cfg.aug_pad
        z1 = a.encode_online(random_shift(batch.obs, pad)).float()
        with torch.no_grad():
            z2 = a.encode_target(random_shift(batch.obs, pad)).float()
            z_next = a.encode_target(random_shift(batch.next_obs, pad)).float()
        with frozen(a.critic):
            loss, _ = a.aux(z1, z2, z_next, batch.action)
        self._step("aux", loss)

    def _step(self, name: str, loss: torch.Tensor) -> None:
        opt = self.agent.optimizers[name]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
