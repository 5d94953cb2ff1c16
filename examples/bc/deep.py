"""Behaviour cloning for the continuous tasks: a seed-stacked Gaussian actor fit by maximum likelihood to the
expert's actions (no reward, no cost learnt)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from algorithms.deep.common import (
    OfflineData,
    StackedAgent,
    StackedGaussianActor,
    config_dict,
    linear_decay,
    make_adam,
    seed_generators,
)


@dataclass(frozen=True)
class BCConfig:
    batch_size: int = 256
    policy_lr: float = 3e-4
    hidden: tuple = (256, 256)
    total_steps: int = 1_000_000

    def to_dict(self) -> dict:
        return config_dict(self)


def bc_loss(log_prob: torch.Tensor) -> torch.Tensor:
    """-E_{(s,a) ~ D^E}[log pi(a|s)], summed over the seed dimension (each seed gets its own gradient)."""
    return -log_prob.mean(-1).sum()


class BC(StackedAgent):
    name = "bc"

    def __init__(self, config: BCConfig, obs_dim: int, act_dim: int, seeds: list[int], device: torch.device):
        self.cfg, self.seeds, self.device = config, list(seeds), device
        gens = seed_generators(self.seeds, "init")
        self.actor = StackedGaussianActor(len(self.seeds), obs_dim, act_dim, gens, config.hidden).to(device)
        self.pi_opt = make_adam(self.actor.parameters(), config.policy_lr)
        self.schedulers = [linear_decay(self.pi_opt, config.total_steps)]
        self.batch_gens = seed_generators(self.seeds, "batches")
        self.step = 0

    def update(self, data: OfflineData) -> dict:
        e = data.sample("expert", self.cfg.batch_size, self.batch_gens)
        loss = bc_loss(self.actor.log_prob(e["observations"], e["actions"]))
        self.pi_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.pi_opt.step()
        for s in self.schedulers:
            s.step()
        self.step += 1
        return {"bc_loss": loss.item() / len(self.seeds)}

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor.mode(obs)

    def modules(self) -> dict:
        return {"actor": self.actor}

    def optimizers(self) -> dict:
        return {"pi_opt": self.pi_opt}
