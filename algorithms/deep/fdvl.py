"""f-DVL (Sikchi et al. 2023, "Dual RL"), chi-square: the paper's offline-RL baseline, which
ignores costs. IDVE's reward side is the same learner (``algorithms.deep.idve`` builds on it).

Networks (seed-stacked, see ``algorithms.deep.common``): double Q^r with Polyak targets, V^r
with layer norm, a tanh-Gaussian actor.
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
    chi2_f_star_t,
    config_dict,
    l1_penalty,
    linear_decay,
    make_adam,
    seed_generators,
    soft_update,
)


@dataclass(frozen=True)
class FDVLConfig:
    lam: float = 0.8                 # temperature lambda (same value as IDVE, Appendix A.3)
    gamma: float = 0.99
    batch_size: int = 256            # Table 4 (f-DVL's own default is 1024)
    value_lr: float = 3e-4           # Table 4
    policy_lr: float = 3e-4          # Table 4
    tau: float = 0.005               # Polyak rate of the Q targets
    awr_temperature: float = 3.0     # actor weight exp(temperature * (Q - V)), clipped
    awr_clip: float = 100.0
    l1: float = 1e-3                 # Table 4, on the value networks
    hidden: tuple = (256, 256)
    total_steps: int = 1_000_000     # for the linear learning-rate decay
    precision: str = "fp32"          # "bf16": matrix products under bfloat16 autocast
    fused_adam: bool = False         # one fused Adam kernel per optimiser

    def to_dict(self) -> dict:
        return config_dict(self)


def q_td_loss(q: torch.Tensor, reward: torch.Tensor, terminal: torch.Tensor, v_next: torch.Tensor,
              gamma: float) -> torch.Tensor:
    """Eq 16: E[(Q(s, a) - (r + gamma (1 - done) V(s')))^2], V(s') held fixed (semi-gradient).

    Tensors are [K, B]; the mean is over the batch, the sum over seeds.
    """
    target = reward + gamma * (1.0 - terminal) * v_next.detach()
    return (q - target).pow(2).mean(-1).sum()


def dual_value_loss(
    q_target: torch.Tensor, v: torch.Tensor, lam: float, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Eq 13 (practical form): E_{d^O}[1{delta^c <= 0} (lam f*(Q(s, a) - V(s)) + (1 - lam) V(s))],
    with Q from the target network (no gradient) and the initial-state term over dataset states.

    The mask drops a flagged move from both terms, i.e. from the data: were it kept in the (1 - lam) V term
    alone, nothing would hold V up in states whose moves are all flagged, V would fall without bound there,
    and Q^r would follow it through the TD target (DEVIATIONS row 27)."""
    x = q_target.detach() - v
    term = lam * chi2_f_star_t(x) + (1.0 - lam) * v
    if mask is not None:
        term = term * mask
    return term.mean(-1).sum()


def weighted_log_likelihood_loss(log_prob: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """-E[weight * log pi(a|s)] (Algorithm 1 line 9 for IDVE; advantage weights for f-DVL)."""
    return -(weight.detach() * log_prob).mean(-1).sum()


class FDVL(StackedAgent):
    """K seeds of f-DVL trained together (one seed per slice of every parameter tensor)."""

    name = "fdvl"

    def __init__(self, config: FDVLConfig, obs_dim: int, act_dim: int, seeds: list[int], device: torch.device):
        self.cfg, self.seeds, self.device = config, list(seeds), device
        k = len(self.seeds)
        gens = seed_generators(self.seeds, "init")
        self.q1 = StackedValue(k, obs_dim + act_dim, gens, config.hidden).to(device)
        self.q2 = StackedValue(k, obs_dim + act_dim, gens, config.hidden).to(device)
        self.q1_target, self.q2_target = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.v = StackedValue(k, obs_dim, gens, config.hidden, layer_norm=True).to(device)
        self.actor = StackedGaussianActor(k, obs_dim, act_dim, gens, config.hidden).to(device)
        self.q_opt = make_adam([*self.q1.parameters(), *self.q2.parameters()], config.value_lr, config.fused_adam)
        self.v_opt = make_adam(self.v.parameters(), config.value_lr, config.fused_adam)
        self.pi_opt = make_adam(self.actor.parameters(), config.policy_lr, config.fused_adam)
        self.schedulers = [linear_decay(o, config.total_steps) for o in (self.q_opt, self.v_opt, self.pi_opt)]
        self.batch_gens = seed_generators(self.seeds, "batches")
        self.step = 0

    # ------------------------------------------------------------------ reward side
    def q_target(self, obs, act):
        return torch.min(self.q1_target(obs, act), self.q2_target(obs, act))

    def update_reward(self, batch: dict, mask: torch.Tensor | None = None) -> dict:
        obs, act = batch["observations"], batch["actions"]
        with torch.no_grad():
            v_next = self.v(batch["next_observations"])
        q_loss = (q_td_loss(self.q1(obs, act), batch["rewards"], batch["terminals"], v_next, self.cfg.gamma)
                  + q_td_loss(self.q2(obs, act), batch["rewards"], batch["terminals"], v_next, self.cfg.gamma)
                  + self.cfg.l1 * (l1_penalty(self.q1) + l1_penalty(self.q2)))
        self.q_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        self.q_opt.step()
        with torch.no_grad():
            qt = self.q_target(obs, act)
        v_loss = dual_value_loss(qt, self.v(obs), self.cfg.lam, mask) + self.cfg.l1 * l1_penalty(self.v)
        self.v_opt.zero_grad(set_to_none=True)
        v_loss.backward()
        self.v_opt.step()
        soft_update(self.q1_target, self.q1, self.cfg.tau)
        soft_update(self.q2_target, self.q2, self.cfg.tau)
        return {"q_loss": q_loss.item() / len(self.seeds), "v_loss": v_loss.item() / len(self.seeds)}

    def actor_weight(self, batch: dict) -> torch.Tensor:
        with torch.no_grad():
            adv = self.q_target(batch["observations"], batch["actions"]) - self.v(batch["observations"])
            return torch.clamp(torch.exp(self.cfg.awr_temperature * adv), max=self.cfg.awr_clip)

    @torch.no_grad()
    def diagnostics(self, data: OfflineData) -> dict:
        """Per seed: ``actor_weight_mass``, the mean actor weight over a fixed sample of the data (near 0: the
        actor has stopped learning)."""
        k = len(self.seeds)
        both = [data.diagnostic_batch(part, k) for part in ("expert", "suboptimal")]
        batch = {key: torch.cat([b[key] for b in both], dim=1) for key in both[0]}
        return {"actor_weight_mass": self.actor_weight(batch).float().mean(-1).tolist()}

    def update_actor(self, batch: dict, weight: torch.Tensor) -> dict:
        loss = weighted_log_likelihood_loss(self.actor.log_prob(batch["observations"], batch["actions"]), weight)
        self.pi_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.pi_opt.step()
        return {"actor_loss": loss.item() / len(self.seeds)}

    def update(self, data: OfflineData) -> dict:
        _, batch = data.mixed(self.cfg.batch_size, self.batch_gens)
        with autocast(self.cfg.precision, self.device):
            out = self.update_reward(batch)
            out.update(self.update_actor(batch, self.actor_weight(batch)))
        self._tick()
        return out

    def _tick(self):
        for s in self.schedulers:
            s.step()
        self.step += 1

    # ------------------------------------------------------------------ acting / state
    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic (mean) actions, obs [K, n, obs_dim] -> [K, n, act_dim]."""
        return self.actor.mode(obs)

    def modules(self) -> dict:
        return {"q1": self.q1, "q2": self.q2, "q1_target": self.q1_target, "q2_target": self.q2_target, "v": self.v,
                "actor": self.actor}

    def optimizers(self) -> dict:
        return {"q_opt": self.q_opt, "v_opt": self.v_opt, "pi_opt": self.pi_opt}
