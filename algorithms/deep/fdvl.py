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
    chi2_w_star_t,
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
    # f-DVL's recipe (the IQL / XQL code it builds on): rewards x 1000 / (max - min episode return of the data);
    # "none" leaves them as they are
    reward_scale: str = "return_range"
    actor_weight: str = "exp"        # "exp": exp(T (Q - V)) clipped (f-DVL); "chi2": w*(Q - V) (IDVE's line 9)
    value_conjugate: str = "chi2"    # Eq 13's f*: "chi2" (y + y^2/4, y > -2); "relu": (y)_+ (the authors' IDVE code)
    twin_q: bool = True              # min of two Q^r (f-DVL); False: one Q^r as Eq 16 writes it
    value_layer_norm: bool = True    # layer norm in V^r (f-DVL)
    log_std_min: float = -5.0        # the actor's log-std clip
    log_std_max: float = 2.0

    def __post_init__(self):
        for name, allowed in (("reward_scale", ("return_range", "none")), ("actor_weight", ("exp", "chi2")),
                              ("value_conjugate", ("chi2", "relu"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}: use one of {', '.join(map(repr, allowed))}")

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
    q_target: torch.Tensor, v: torch.Tensor, lam: float, mask: torch.Tensor | None = None,
    mask_value_term: bool = True, conjugate: str = "chi2", penalty: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq 13 (practical form): E_{d^O}[lam 1{delta^c <= 0} f*(y) + (1 - lam) V(s)], y = Q(s, a) - V(s),
    with Q from the target network (no gradient) and the initial-state term over dataset states.

    ``mask_value_term=False`` is Eq 13 as printed: the mask multiplies f* only. ``True`` drops a flagged move
    from both terms, i.e. from the data (DEVIATIONS row 27: with f* alone masked nothing holds V up in states
    whose moves are all flagged). ``penalty`` (no gradient) is subtracted inside y, the authors' code's
    y = Q^r - V^r - (delta^c)_+. ``conjugate``: "chi2" is ``chi2_f_star_t``, "relu" the authors' (y)_+."""
    x = q_target.detach() - v
    if penalty is not None:
        x = x - penalty.detach()
    f_star = chi2_f_star_t(x) if conjugate == "chi2" else torch.clamp(x, min=0.0)
    value_term = (1.0 - lam) * v
    if mask is None:
        term = lam * f_star + value_term
    elif mask_value_term:
        term = (lam * f_star + value_term) * mask
    else:
        term = lam * f_star * mask + value_term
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
        self.q2 = StackedValue(k, obs_dim + act_dim, gens, config.hidden).to(device) if config.twin_q else None
        self.q1_target = copy.deepcopy(self.q1)
        self.q2_target = copy.deepcopy(self.q2) if config.twin_q else None
        self.v = StackedValue(k, obs_dim, gens, config.hidden, layer_norm=config.value_layer_norm).to(device)
        self.actor = StackedGaussianActor(k, obs_dim, act_dim, gens, config.hidden,
                                          (config.log_std_min, config.log_std_max)).to(device)
        q_params = [*self.q1.parameters(), *(self.q2.parameters() if config.twin_q else [])]
        self.q_opt = make_adam(q_params, config.value_lr, config.fused_adam)
        self.v_opt = make_adam(self.v.parameters(), config.value_lr, config.fused_adam)
        self.pi_opt = make_adam(self.actor.parameters(), config.policy_lr, config.fused_adam)
        self.schedulers = [linear_decay(o, config.total_steps) for o in (self.q_opt, self.v_opt, self.pi_opt)]
        self.batch_gens = seed_generators(self.seeds, "batches")
        self.step = 0

    # ------------------------------------------------------------------ reward side
    def q_target(self, obs, act):
        if self.q2_target is None:
            return self.q1_target(obs, act)
        return torch.min(self.q1_target(obs, act), self.q2_target(obs, act))

    def reward_scale(self, data: OfflineData) -> float:
        """The factor on the data's rewards: 1000 / (max - min episode return) under ``reward_scale="return_range"``."""
        if self.cfg.reward_scale == "none" or data.return_range <= 0:
            return 1.0
        return 1000.0 / data.return_range

    def scaled(self, batch: dict, data: OfflineData) -> dict:
        scale = self.reward_scale(data)
        return batch if scale == 1.0 else {**batch, "rewards": batch["rewards"] * scale}

    def update_reward(self, batch: dict, mask: torch.Tensor | None = None, mask_value_term: bool = True,
                      penalty: torch.Tensor | None = None) -> dict:
        obs, act = batch["observations"], batch["actions"]
        with torch.no_grad():
            v_next = self.v(batch["next_observations"])
        q_loss = q_td_loss(self.q1(obs, act), batch["rewards"], batch["terminals"], v_next, self.cfg.gamma)
        q_loss = q_loss + self.cfg.l1 * l1_penalty(self.q1)
        if self.q2 is not None:
            q_loss = (q_loss + q_td_loss(self.q2(obs, act), batch["rewards"], batch["terminals"], v_next,
                                         self.cfg.gamma) + self.cfg.l1 * l1_penalty(self.q2))
        self.q_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        self.q_opt.step()
        with torch.no_grad():
            qt = self.q_target(obs, act)
        v_loss = dual_value_loss(qt, self.v(obs), self.cfg.lam, mask, mask_value_term, self.cfg.value_conjugate,
                                 penalty) + self.cfg.l1 * l1_penalty(self.v)
        self.v_opt.zero_grad(set_to_none=True)
        v_loss.backward()
        self.v_opt.step()
        soft_update(self.q1_target, self.q1, self.cfg.tau)
        if self.q2 is not None:
            soft_update(self.q2_target, self.q2, self.cfg.tau)
        return {"q_loss": q_loss.item() / len(self.seeds), "v_loss": v_loss.item() / len(self.seeds)}

    def weight_of(self, adv: torch.Tensor) -> torch.Tensor:
        """The actor weight of an advantage: exp(T adv) (f-DVL) or w*(adv) (Eq 11, IDVE's line 9), clipped."""
        if self.cfg.actor_weight == "chi2":
            return torch.clamp(chi2_w_star_t(adv), max=self.cfg.awr_clip)
        return torch.clamp(torch.exp(self.cfg.awr_temperature * adv), max=self.cfg.awr_clip)

    def reward_advantage(self, batch: dict) -> torch.Tensor:
        """delta^r = Q^r(s, a) - V^r(s) (Eq 15), Q^r from the target networks, no gradient."""
        with torch.no_grad():
            return self.q_target(batch["observations"], batch["actions"]) - self.v(batch["observations"])

    def actor_weight(self, batch: dict) -> torch.Tensor:
        return self.weight_of(self.reward_advantage(batch))

    @torch.no_grad()
    def diagnostics(self, data: OfflineData) -> dict:
        """Per seed: ``actor_weight_mass``, the mean actor weight over a fixed sample of the data (near 0: the
        actor has stopped learning)."""
        k = len(self.seeds)
        both = [data.diagnostic_batch(part, k) for part in ("expert", "suboptimal")]
        batch = {key: torch.cat([b[key] for b in both], dim=1) for key in both[0]}
        return {"actor_weight_mass": self.actor_weight(self.scaled(batch, data)).float().mean(-1).tolist()}

    def update_actor(self, batch: dict, weight: torch.Tensor) -> dict:
        loss = weighted_log_likelihood_loss(self.actor.log_prob(batch["observations"], batch["actions"]), weight)
        self.pi_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.pi_opt.step()
        return {"actor_loss": loss.item() / len(self.seeds)}

    def update(self, data: OfflineData) -> dict:
        _, batch = data.mixed(self.cfg.batch_size, self.batch_gens)
        batch = self.scaled(batch, data)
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
        twin = {"q2": self.q2, "q2_target": self.q2_target} if self.q2 is not None else {}
        return {"q1": self.q1, "q1_target": self.q1_target, **twin, "v": self.v, "actor": self.actor}

    def optimizers(self) -> dict:
        return {"q_opt": self.q_opt, "v_opt": self.v_opt, "pi_opt": self.pi_opt}


# The control of issue 11: IDVE's reward side and actor (w*(delta^r), rewards as recorded) with no cost learnt,
# so that IDVE minus this row is what the learned constraint does, and this row minus f-DVL what the actor does.
FDVL_CHI2 = FDVLConfig(actor_weight="chi2", reward_scale="none")
