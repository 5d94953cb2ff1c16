"""Continuous IDVE (paper Sections 5.2-5.3, Algorithm 1, Appendix A.3) and its ablations.

Reward side: f-DVL's Q^r (Eq 16) and V^r (Eq 13), with Eq 13's mask 1{delta^c <= 0} applied as
an absorbing floor on flagged moves (``absorb_flagged_moves``; DEVIATIONS row 29); cost side: Q^c by
the behavioural gap to the expert (Eq 14) against a violation-action buffer, V^c(s') as the
largest discounted cost that leads into s' (Section 5.3, line 8); the actor by weighted
log-likelihood (line 9). Offline-RL warm-up first (line 2).

Ablations are configurations: ``sparsity=False`` is IDVE w/o S (no clip in Eq 14),
``use_violation_buffer=False`` is IDVE w/o A (no violation term: expert density only).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from algorithms.deep.common import (
    OfflineData,
    StackedValue,
    autocast,
    chi2_w_star_t,
    l1_penalty,
    linear_decay,
    make_adam,
    randint_per_seed,
    seed_generators,
)
from algorithms.deep.fdvl import FDVL, FDVLConfig


@dataclass(frozen=True)
class IDVEConfig(FDVLConfig):
    """Table 4 / Appendix A.3 defaults; lambda 0.8 (0.7 for Walker: ``registry.ENV_OVERRIDES``)."""

    alpha: float = -10.0               # clipping coefficient (Table 4)
    sparsity: bool = True              # False: IDVE w/o S
    use_violation_buffer: bool = True  # False: IDVE w/o A
    buffer_size: int = 10_000          # Table 4
    violation_k: int = 500             # Table 4: top-K violating actions added per refresh
    refresh_every: int = 2_500         # buffer refresh period (authors' code)
    candidates: int = 2_048            # expert states scored per refresh
    warmup_steps: int = 10_000         # offline-RL warm-up (line 2; authors' code: 10k)
    cost_lr: float = 3e-4
    vc_expectile: float = 0.9          # V^c(s') ~ max gamma Q^c(s, a): an upper expectile
    actor_weight: str = "chi2"         # "chi2": 1{dc<=0} w*(dr) (line 9); "exp": 1{dc<=0} exp(T dr)
    cost_anchor: float = 1.0           # weight of E_{d^E}[Q^c(s, a)^2]: expert moves cost 0 (DEVIATIONS row 28)
    # what a flagged move (delta^c > 0) does on the reward side: "absorbing" ends the episode there with the
    # data's lowest return (DEVIATIONS row 29); "dropped" removes it from Eq 13's data (row 27)
    flagged_moves: str = "absorbing"

    def __post_init__(self):
        if self.flagged_moves not in ("absorbing", "dropped"):
            raise ValueError(f"flagged_moves={self.flagged_moves!r}: use 'absorbing' or 'dropped'")


def behavioural_gap_loss(dr_expert, dc_expert, dr_violation, dc_violation, alpha: float, sparsity: bool = True,
                         use_violation: bool = True) -> torch.Tensor:
    """Eq 14 as a loss (its negative):

        -( E_{d^E}[(dr - (dc)_+ - alpha)_+] - E_{d^v}[(dr - dc - alpha)_+] )

    where dr = Q^r - V^r (no gradient) and dc = Q^c - V^c. Without sparsity the outer clip
    ``(.)_+`` is dropped. In the violation term dc enters without ``(.)_+``: below 0 the clipped
    form is flat, so a cost that starts slightly negative would never rise (the authors' JAX code
    escapes the tie at 0 through jnp.maximum's gradient of 1/2).
    """
    def clip(x):
        return torch.clamp(x, min=0.0) if sparsity else x

    expert_term = clip(dr_expert.detach() - torch.clamp(dc_expert, min=0.0) - alpha).mean(-1)
    loss = -expert_term
    if use_violation:
        loss = loss + clip(dr_violation.detach() - dc_violation - alpha).mean(-1)
    return loss.sum()


def reward_floor(min_reward: float, gamma: float) -> float:
    """The lowest return the data allow, min(min r, 0) / (1 - gamma): never above the 0 of a terminal state."""
    return min(min_reward, 0.0) / (1.0 - gamma)


def absorb_flagged_moves(batch: dict, keep: torch.Tensor, floor: float) -> dict:
    """Reward side of the cost mask (Eq 13's 1{delta^c <= 0}, DEVIATIONS row 29): a flagged move
    (``keep`` = 0) ends the episode with reward ``floor``, so its Q^r target r + gamma (1 - done) V^r(s')
    becomes ``floor`` and a state whose every move is flagged gets a bounded, low V^r that the TD targets
    carry back to the moves leading into it."""
    flagged = keep <= 0
    return {**batch, "rewards": torch.where(flagged, torch.full_like(batch["rewards"], floor), batch["rewards"]),
            "terminals": torch.where(flagged, torch.ones_like(batch["terminals"]), batch["terminals"])}


def cost_value_loss(v_next: torch.Tensor, q_cost: torch.Tensor, gamma: float, expectile: float) -> torch.Tensor:
    """Line 8 / Section 5.3: V^c(s') tracks max over (s, a, s') of gamma Q^c(s, a); fitted as the
    ``expectile`` of gamma Q^c(s, a) (no gradient into Q^c)."""
    u = gamma * q_cost.detach() - v_next
    weight = torch.where(u > 0, torch.full_like(u, expectile), torch.full_like(u, 1.0 - expectile))
    return (weight * u.pow(2)).mean(-1).sum()


class ViolationBuffer:
    """Per seed, pairs (s_e, a_v) of an expert state and an action of the current actor that
    deviates from the expert (Appendix A.3): a refresh scores candidates by
    Q^r(s_e, a_v) - Q^r(s_e, a_e), adds the top K; past capacity the entries with the lowest
    Q^r(s_e, a_v) - V^r(s_e) are evicted."""

    def __init__(self, k: int, capacity: int, obs_dim: int, act_dim: int, device):
        self.capacity = capacity
        self.obs = torch.zeros(k, 0, obs_dim, device=device)
        self.act = torch.zeros(k, 0, act_dim, device=device)

    def __len__(self) -> int:
        return self.obs.shape[1]

    def add(self, obs, act, gap, top_k: int) -> None:
        """obs [K, M, d], act [K, M, a], gap [K, M] = Q^r(s_e, a_v) - Q^r(s_e, a_e): keep the top_k."""
        idx = torch.topk(gap, min(top_k, gap.shape[1]), dim=1).indices
        self.obs = torch.cat([self.obs, torch.take_along_dim(obs, idx[..., None], 1)], dim=1)
        self.act = torch.cat([self.act, torch.take_along_dim(act, idx[..., None], 1)], dim=1)

    def evict(self, advantage: torch.Tensor) -> None:
        """advantage [K, N] = Q^r(s_e, a_v) - V^r(s_e) of every entry: keep the ``capacity`` highest."""
        if len(self) <= self.capacity:
            return
        idx = torch.topk(advantage, self.capacity, dim=1).indices
        self.obs = torch.take_along_dim(self.obs, idx[..., None], 1)
        self.act = torch.take_along_dim(self.act, idx[..., None], 1)

    def sample(self, n: int, generators: list[torch.Generator]) -> tuple[torch.Tensor, torch.Tensor]:
        idx = randint_per_seed(generators, len(self), n, self.obs.device)
        return torch.take_along_dim(self.obs, idx[..., None], 1), torch.take_along_dim(self.act, idx[..., None], 1)

    def state_dict(self) -> dict:
        return {"obs": self.obs, "act": self.act}

    def load_state_dict(self, state) -> None:
        self.obs, self.act = state["obs"], state["act"]


class IDVE(FDVL):
    name = "idve"

    def __init__(self, config: IDVEConfig, obs_dim: int, act_dim: int, seeds: list[int], device: torch.device):
        super().__init__(config, obs_dim, act_dim, seeds, device)
        k = len(self.seeds)
        gens = seed_generators(self.seeds, "cost-init")
        self.qc = StackedValue(k, obs_dim + act_dim, gens, config.hidden).to(device)
        self.vc = StackedValue(k, obs_dim, gens, config.hidden).to(device)
        self.qc_opt = make_adam(self.qc.parameters(), config.cost_lr, config.fused_adam)
        self.vc_opt = make_adam(self.vc.parameters(), config.cost_lr, config.fused_adam)
        # the cost side starts after the warm-up: its learning rate decays over the remaining steps
        self.cost_schedulers = [linear_decay(o, max(1, config.total_steps - config.warmup_steps))
                                for o in (self.qc_opt, self.vc_opt)]
        self.buffer = ViolationBuffer(k, config.buffer_size, obs_dim, act_dim, device)
        self.sample_gens = seed_generators(self.seeds, "violation-actions")

    # ------------------------------------------------------------------ cost side
    def cost_advantage(self, obs, act) -> torch.Tensor:
        """delta^c = Q^c(s, a) - V^c(s) (Eq 15)."""
        return self.qc(obs, act) - self.vc(obs)

    @torch.no_grad()
    def refresh_buffer(self, data: OfflineData) -> None:
        e = data.sample("expert", self.cfg.candidates, self.sample_gens)
        a_v, _ = self.actor.sample(e["observations"], self.sample_gens)
        gap = self.q_target(e["observations"], a_v) - self.q_target(e["observations"], e["actions"])
        self.buffer.add(e["observations"], a_v, gap, self.cfg.violation_k)
        adv = self.q_target(self.buffer.obs, self.buffer.act) - self.v(self.buffer.obs)
        self.buffer.evict(adv)

    def update_cost(self, expert: dict, batch: dict) -> dict:
        cfg = self.cfg
        obs_e, act_e = expert["observations"], expert["actions"]
        n = obs_e.shape[1]
        if cfg.use_violation_buffer and len(self.buffer):
            obs_v, act_v = self.buffer.sample(n, self.batch_gens)
        else:
            obs_v, act_v = obs_e, act_e
        with torch.no_grad():
            dr_e = self.q_target(obs_e, act_e) - self.v(obs_e)
            dr_v = self.q_target(obs_v, act_v) - self.v(obs_v)
            vc_e, vc_v = self.vc(obs_e), self.vc(obs_v)
        qc_loss = behavioural_gap_loss(dr_e, self.qc(obs_e, act_e) - vc_e, dr_v, self.qc(obs_v, act_v) - vc_v,
                                       cfg.alpha, cfg.sparsity, cfg.use_violation_buffer and len(self.buffer) > 0)
        if cfg.cost_anchor:
            # without it Q^c and V^c can rise together (a shift b of Q^c moves delta^c by (1 - gamma) b) without bound
            qc_loss = qc_loss + cfg.cost_anchor * self.qc(obs_e, act_e).pow(2).mean(-1).sum()
        qc_loss = qc_loss + cfg.l1 * l1_penalty(self.qc)
        self.qc_opt.zero_grad(set_to_none=True)
        qc_loss.backward()
        self.qc_opt.step()
        with torch.no_grad():
            q_cost = self.qc(batch["observations"], batch["actions"])
        vc_loss = cost_value_loss(self.vc(batch["next_observations"]), q_cost, cfg.gamma, cfg.vc_expectile)
        vc_loss = vc_loss + cfg.l1 * l1_penalty(self.vc)
        self.vc_opt.zero_grad(set_to_none=True)
        vc_loss.backward()
        self.vc_opt.step()
        for sched in self.cost_schedulers:
            sched.step()
        return {"qc_loss": qc_loss.item() / len(self.seeds), "vc_loss": vc_loss.item() / len(self.seeds)}

    def actor_weight(self, batch: dict, mask: torch.Tensor | None = None) -> torch.Tensor:
        if self.cfg.actor_weight == "exp":
            weight = super().actor_weight(batch)
        else:
            with torch.no_grad():
                dr = self.q_target(batch["observations"], batch["actions"]) - self.v(batch["observations"])
                weight = torch.clamp(chi2_w_star_t(dr), max=self.cfg.awr_clip)
        return weight if mask is None else weight * mask

    def update(self, data: OfflineData) -> dict:
        with autocast(self.cfg.precision, self.device):
            return self._update(data)

    def _update(self, data: OfflineData) -> dict:
        expert, batch = data.mixed(self.cfg.batch_size, self.batch_gens)
        if self.step < self.cfg.warmup_steps:           # line 2: offline-RL warm-up
            out = self.update_reward(batch)
            out.update(self.update_actor(batch, super().actor_weight(batch)))
            self._tick()
            return out
        if self.cfg.use_violation_buffer and (self.step - self.cfg.warmup_steps) % self.cfg.refresh_every == 0:
            self.refresh_buffer(data)                    # line 4
        with torch.no_grad():
            mask = (self.cost_advantage(batch["observations"], batch["actions"]) <= 0).float()
        if self.cfg.flagged_moves == "absorbing":        # lines 5-6
            out = self.update_reward(absorb_flagged_moves(batch, mask, reward_floor(data.min_reward, self.cfg.gamma)))
        else:
            out = self.update_reward(batch, mask)
        out.update(self.update_cost(expert, batch))      # lines 7-8
        out.update(self.update_actor(batch, self.actor_weight(batch, mask)))   # line 9
        out["unmasked_fraction"] = float(mask.mean())
        self._tick()
        return out

    @torch.no_grad()
    def diagnostics(self, data: OfflineData) -> dict:
        """Per seed, on fixed samples of the data: ``expert_flagged_share`` (expert moves with delta^c > 0),
        ``batch_flagged_share`` (moves of a half/half batch with delta^c > 0) and ``actor_weight_mass`` (mean of
        line 9's weight 1{delta^c <= 0} w(delta^r)). Most expert moves flagged, or a mass near 0, mark a
        degenerate run (``bench.continuous``)."""
        k = len(self.seeds)
        expert, sub = data.diagnostic_batch("expert", k), data.diagnostic_batch("suboptimal", k)
        batch = {key: torch.cat([expert[key], sub[key]], dim=1) for key in expert}
        flagged_e = (self.cost_advantage(expert["observations"], expert["actions"]) > 0).float()
        mask = (self.cost_advantage(batch["observations"], batch["actions"]) <= 0).float()
        warm = self.step <= self.cfg.warmup_steps
        weight = FDVL.actor_weight(self, batch) if warm else self.actor_weight(batch, mask)
        return {"expert_flagged_share": flagged_e.mean(-1).tolist(),
                "batch_flagged_share": (1 - mask).mean(-1).tolist(),
                "actor_weight_mass": weight.float().mean(-1).tolist()}

    @torch.no_grad()
    def cost_of(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The learned cost of a move, (Q^c(s, a) - V^c(s))_+ ([K, B])."""
        return torch.clamp(self.cost_advantage(obs, act), min=0.0)

    def modules(self) -> dict:
        return {**super().modules(), "qc": self.qc, "vc": self.vc}

    def optimizers(self) -> dict:
        return {**super().optimizers(), "qc_opt": self.qc_opt, "vc_opt": self.vc_opt}

    def extra_state(self) -> dict:
        return {"buffer": self.buffer.state_dict(), "sample_gens": [g.get_state() for g in self.sample_gens],
                "cost_schedulers": [s.state_dict() for s in self.cost_schedulers]}

    def load_extra_state(self, state: dict) -> None:
        self.buffer.load_state_dict(state["buffer"])
        for g, st in zip(self.sample_gens, state["sample_gens"]):
            g.set_state(st)
        for s, st in zip(self.cost_schedulers, state["cost_schedulers"]):
            s.load_state_dict(st)


IDVE_WO_S = IDVEConfig(sparsity=False)
IDVE_WO_A = IDVEConfig(use_violation_buffer=False)
