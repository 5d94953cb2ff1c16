"""Offline IQ-Learn (Garg et al. 2021): the paper's offline-IL baseline, trained on expert data only.

Soft Q with a SAC-style actor and a fixed entropy temperature (learning it breaks HalfCheetah,
per the method's issue tracker); V(s) = Q(s, a ~ pi) - temp * log pi(a | s); chi-square
regulariser (alpha = 0.5).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch

from algorithms.deep.common import (
    OfflineData,
    StackedAgent,
    StackedGaussianActor,
    StackedValue,
    autocast,
    config_dict,
    linear_decay,
    make_adam,
    seed_generators,
    soft_update,
)


@dataclass(frozen=True)
class IQLearnConfig:
    gamma: float = 0.99
    alpha: float = 0.5               # chi-square regulariser weight
    temperature: float = 0.01        # fixed entropy temperature
    batch_size: int = 256
    critic_lr: float = 3e-4
    policy_lr: float = 3e-4
    tau: float = 0.005
    hidden: tuple = (256, 256)
    total_steps: int = 1_000_000
    precision: str = "fp32"
    fused_adam: bool = False

    def to_dict(self) -> dict:
        return config_dict(self)


def iq_loss(q: torch.Tensor, v: torch.Tensor, v_next: torch.Tensor, terminal: torch.Tensor, gamma: float,
            alpha: float) -> torch.Tensor:
    """-E_E[r_hat] + E_E[V(s) - gamma V(s')] + E_E[r_hat^2] / (4 alpha),  r_hat = Q(s, a) - gamma V(s'),
    V(s') = 0 past a terminal. Tensors [K, B]; mean over the batch, sum over seeds."""
    v_next = (1.0 - terminal) * v_next
    r_hat = q - gamma * v_next
    return (-r_hat + (v - gamma * v_next) + r_hat.pow(2) / (4.0 * alpha)).mean(-1).sum()


class IQLearn(StackedAgent):
    name = "iqlearn"

    def __init__(self, config: IQLearnConfig, obs_dim: int, act_dim: int, seeds: list[int], device: torch.device):
        self.cfg, self.seeds, self.device = config, list(seeds), device
        k = len(self.seeds)
        gens = seed_generators(self.seeds, "init")
        self.q = StackedValue(k, obs_dim + act_dim, gens, config.hidden).to(device)
        self.q_target = copy.deepcopy(self.q)
        self.actor = StackedGaussianActor(k, obs_dim, act_dim, gens, config.hidden).to(device)
        self.q_opt = make_adam(self.q.parameters(), config.critic_lr, config.fused_adam)
        self.pi_opt = make_adam(self.actor.parameters(), config.policy_lr, config.fused_adam)
        self.schedulers = [linear_decay(o, config.total_steps) for o in (self.q_opt, self.pi_opt)]
        self.batch_gens = seed_generators(self.seeds, "batches")
        self.step = 0

    def soft_value(self, q_net, obs) -> torch.Tensor:
        a, logp = self.actor.sample(obs, self.batch_gens)
        return q_net(obs, a) - self.cfg.temperature * logp

    def update(self, data: OfflineData) -> dict:
        with autocast(self.cfg.precision, self.device):
            return self._update(data)

    def _update(self, data: OfflineData) -> dict:
        cfg = self.cfg
        e = data.sample("expert", cfg.batch_size, self.batch_gens)
        obs, act = e["observations"], e["actions"]
        with torch.no_grad():
            v_next_target = self.soft_value(self.q_target, e["next_observations"])
        v = self.soft_value(self.q, obs)
        v_next = self.soft_value(self.q, e["next_observations"])
        # the "V(s') inside r_hat" uses the online network (IQ-Learn's online target form); the
        # target network only anchors it: average the two for stability
        loss = iq_loss(self.q(obs, act), v, 0.5 * (v_next + v_next_target), e["terminals"], cfg.gamma, cfg.alpha)
        self.q_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.q_opt.step()
        a, logp = self.actor.sample(obs, self.batch_gens)
        pi_loss = (cfg.temperature * logp - self.q(obs, a)).mean(-1).sum()
        self.pi_opt.zero_grad(set_to_none=True)
        pi_loss.backward()
        self.pi_opt.step()
        soft_update(self.q_target, self.q, cfg.tau)
        for s in self.schedulers:
            s.step()
        self.step += 1
        return {"iq_loss": loss.item() / len(self.seeds), "actor_loss": pi_loss.item() / len(self.seeds)}

    @torch.no_grad()
    def recovered_reward(self, obs, act, next_obs, terminal) -> torch.Tensor:
        """r_hat(s, a) = Q(s, a) - gamma (1 - done) V(s') (what the paper's Figure 7 shows)."""
        return self.q(obs, act) - self.cfg.gamma * (1.0 - terminal) * self.soft_value(self.q, next_obs)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor.mode(obs)

    def modules(self) -> dict:
        return {"q": self.q, "q_target": self.q_target, "actor": self.actor}

    def optimizers(self) -> dict:
        return {"q_opt": self.q_opt, "pi_opt": self.pi_opt}
