"""Continuous IDVE (paper Sections 5.2-5.3, Algorithm 1, Appendix A.3), its ablations, the authors' code and our
variants: one algorithm, configurations of it.

Reward side: f-DVL's Q^r (Eq 16) and V^r (Eq 13); cost side: Q^c by the behavioural gap to the expert (Eq 14)
against a violation-action buffer, V^c by Algorithm 1 line 8; the actor by weighted log-likelihood (line 9),
after an offline-RL warm-up (line 2). How the learned cost reaches the reward side is ``flagged_moves``:

- ``"masked"`` (`idve`): Eq 13 as printed, lam E[1{delta^c <= 0} f*(delta^r)] + (1 - lam) E[V^r];
- ``"dropped"``: the mask on both terms (a flagged move leaves the data; DEVIATIONS row 27);
- ``"absorbing"`` (`idve_floor`): a flagged move ends its episode with the data's lowest return (row 29);
- ``"penalised"`` (`idve_code`): the authors' y = delta^r - (delta^c)_+ inside f* and in the actor weight.

Ablations are configurations: ``sparsity=False`` is IDVE w/o S (no clips in Eq 14),
``use_violation_buffer=False`` is IDVE w/o A (no violation term: expert density only).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from algorithms.deep.common import (
    OfflineData,
    StackedValue,
    autocast,
    l1_penalty,
    linear_decay,
    make_adam,
    randint_per_seed,
    seed_generators,
)
from algorithms.deep.fdvl import FDVL, FDVLConfig

FLAGGED_MOVES = ("masked", "dropped", "absorbing", "penalised")


@dataclass(frozen=True)
class IDVEConfig(FDVLConfig):
    """The paper as written (Eq 12-16, Algorithm 1, Table 4): lambda 0.8 (0.7 for Walker:
    ``registry.ENV_OVERRIDES``); where the paper is silent or ill-posed, the authors' code (DEVIATIONS rows 43-50)."""

    reward_scale: str = "none"         # the paper and the authors' code use the rewards as recorded
    actor_weight: str = "chi2"         # line 9: 1{delta^c <= 0} w*(delta^r)
    alpha: float = -10.0               # clipping coefficient (Table 4)
    sparsity: bool = True              # False: IDVE w/o S (no (.)_+ clips in Eq 14)
    expert_clip: bool = True           # the outer (.)_+ of Eq 14's expert term (the authors' code has none)
    violation_cost_clip: bool = True   # max(delta^c, 0) in Eq 14's violation term (False: delta^c as it is, row 24)
    violation_alpha: float | None = None   # the violation term's clip level; None: ``alpha`` (authors' code: 0)
    use_violation_buffer: bool = True  # False: IDVE w/o A
    buffer_rule: str = "gap"           # "gap": A.3's top-K of Q^r(s_e, a_v) - Q^r(s_e, a_e); "least_likely": authors'
    buffer_size: int = 10_000          # Table 4
    violation_k: int = 500             # Table 4: top-K violating actions added per refresh
    refresh_every: int = 2_500         # buffer refresh period (authors' code)
    candidates: int = 2_048            # expert states scored per refresh ("least_likely": all of them)
    warmup_steps: int = 10_000         # offline-RL warm-up (line 2; authors' code: 10k)
    warmup_actor: str = "own"          # actor weight in the warm-up: "own" (no mask) or "exp" (f-DVL's exp(T adv))
    cost_lr: float = 3e-4
    zero_init_cost: bool = True        # line 1: Q^c = 0, V^c = 0 at the start
    gap_weight: float = 1.0            # weight of Eq 14 in the Q^c loss (authors' code: l1_ratio 0.99)
    violation_l2: float = 0.0          # weight of E_{B^v}[Q^c^2] (authors' code: 1 - l1_ratio = 0.01)
    cost_anchor: float = 0.0           # weight of E_{d^E}[Q^c^2] (authors' code: reg_cof 0.02; idve_floor: 1.0)
    cost_value: str = "hinge"          # line 8: "hinge" (its sign fixed, authors' terms) or "expectile" (row 23)
    vc_expectile: float = 0.9          # ("expectile") V^c(s') ~ max gamma Q^c(s, a): an upper expectile
    vc_next_weight: float = 0.01       # ("hinge") weight of E[(V^c(s'))_+] (authors' pull-down)
    vc_expert_anchor: float = 1.0      # ("hinge") weight of E_{d^E}[V^c(s)^2], the authors' expert anchor
    # delta^c on the reward side: "q" (Eq 15) or "next_value" (authors' --use-q False)
    cost_advantage_form: str = "q"
    flagged_moves: str = "masked"

    def __post_init__(self):
        super().__post_init__()
        for name, allowed in (("flagged_moves", FLAGGED_MOVES), ("buffer_rule", ("gap", "least_likely")),
                              ("warmup_actor", ("own", "exp")), ("cost_value", ("hinge", "expectile")),
                              ("cost_advantage_form", ("q", "next_value"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}: use one of {', '.join(map(repr, allowed))}")


def behavioural_gap_loss(dr_expert, dc_expert, dr_violation, dc_violation, alpha: float, sparsity: bool = True,
                         use_violation: bool = True, expert_clip: bool = True, violation_cost_clip: bool = True,
                         violation_alpha: float | None = None) -> torch.Tensor:
    """Eq 14 as a loss (its negative):

        -( E_{d^E}[(dr - (dc)_+ - alpha)_+] - E_{d^v}[(dr - (dc)_+ - alpha)_+] )

    where dr = Q^r - V^r (no gradient) and dc = Q^c - V^c. Without sparsity both outer clips ``(.)_+`` go;
    ``expert_clip=False`` drops the expert term's alone (the authors' code); ``violation_cost_clip=False`` puts
    dc for (dc)_+ in the violation term (row 24); ``violation_alpha`` is that term's clip level (default alpha).
    """
    def clip(x, on=True):
        return torch.clamp(x, min=0.0) if (sparsity and on) else x

    expert_term = clip(dr_expert.detach() - torch.clamp(dc_expert, min=0.0) - alpha, expert_clip).mean(-1)
    loss = -expert_term
    if use_violation:
        a_v = alpha if violation_alpha is None else violation_alpha
        dc_v = torch.clamp(dc_violation, min=0.0) if violation_cost_clip else dc_violation
        loss = loss + clip(dr_violation.detach() - dc_v - a_v).mean(-1)
    return loss.sum()


def reward_floor(min_reward: float, gamma: float) -> float:
    """The lowest return the data allow, min(min r, 0) / (1 - gamma): never above the 0 of a terminal state."""
    return min(min_reward, 0.0) / (1.0 - gamma)


def absorb_flagged_moves(batch: dict, keep: torch.Tensor, floor: float) -> dict:
    """Reward side of the cost mask under ``flagged_moves="absorbing"`` (DEVIATIONS row 29): a flagged move
    (``keep`` = 0) ends the episode with reward ``floor``, so its Q^r target r + gamma (1 - done) V^r(s')
    becomes ``floor`` and a state whose every move is flagged gets a bounded, low V^r that the TD targets
    carry back to the moves leading into it."""
    flagged = keep <= 0
    return {**batch, "rewards": torch.where(flagged, torch.full_like(batch["rewards"], floor), batch["rewards"]),
            "terminals": torch.where(flagged, torch.ones_like(batch["terminals"]), batch["terminals"])}


def cost_value_loss(v_next: torch.Tensor, q_cost: torch.Tensor, gamma: float, expectile: float) -> torch.Tensor:
    """Our line 8 (``cost_value="expectile"``, row 23): V^c(s') tracks Section 5.3's max over (s, a, s') of
    gamma Q^c(s, a); fitted as the ``expectile`` of gamma Q^c(s, a) (no gradient into Q^c)."""
    u = gamma * q_cost.detach() - v_next
    weight = torch.where(u > 0, torch.full_like(u, expectile), torch.full_like(u, 1.0 - expectile))
    return (weight * u.pow(2)).mean(-1).sum()


def hinge_cost_value_loss(v_next: torch.Tensor, q_cost: torch.Tensor, terminals: torch.Tensor,
                          v_expert: torch.Tensor, gamma: float, next_weight: float = 0.01,
                          expert_anchor: float = 1.0) -> torch.Tensor:
    """Line 8, min E[min(gamma V^c(s') - Q^c(s, a), 0)], with its sign fixed as in the authors' code
    (``cost_value="hinge"``, row 44): minimised as printed it drives V^c to -inf. In our sign (costs >= 0):

        E[((Q^c(s, a))_+ - gamma (1 - done) V^c(s'))_+] + next_weight E[(V^c(s'))_+] + expert_anchor E_{d^E}[V^c(s)^2]

    the hinge lifts V^c(s') to the largest discounted-back cost of a move into s' (Sec 5.3), the second term
    pulls it down to that bound, the third holds expert states at 0 (no gradient into Q^c)."""
    hinge = torch.clamp(torch.clamp(q_cost.detach(), min=0.0) - gamma * (1.0 - terminals) * v_next, min=0.0)
    return (hinge.mean(-1) + next_weight * torch.clamp(v_next, min=0.0).mean(-1)
            + expert_anchor * v_expert.pow(2).mean(-1)).sum()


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

    def keep_newest(self) -> None:
        """Past capacity, drop the oldest entries (a queue: the authors' replay of the refreshes)."""
        if len(self) > self.capacity:
            self.obs, self.act = self.obs[:, -self.capacity:], self.act[:, -self.capacity:]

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
        self.qc = StackedValue(k, obs_dim + act_dim, gens, config.hidden, zero_init=config.zero_init_cost).to(device)
        self.vc = StackedValue(k, obs_dim, gens, config.hidden, zero_init=config.zero_init_cost).to(device)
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

    def reward_side_cost(self, batch: dict) -> torch.Tensor:
        """The delta^c that the mask (or the penalty) of the reward side and the actor read ([K, B], no
        gradient): Eq 15's Q^c(s, a) - V^c(s), or the authors' (1 - done) V^c(s') - V^c(s)."""
        with torch.no_grad():
            if self.cfg.cost_advantage_form == "next_value":
                return ((1.0 - batch["terminals"]) * self.vc(batch["next_observations"])
                        - self.vc(batch["observations"]))
            return self.cost_advantage(batch["observations"], batch["actions"])

    @torch.no_grad()
    def refresh_buffer(self, data: OfflineData) -> None:
        """Line 4. ``buffer_rule="gap"`` (A.3): actor samples a_v at sampled expert states, the top K by
        Q^r(s_e, a_v) - Q^r(s_e, a_e) join, past capacity the lowest Q^r(s_e, a_v) - V^r(s_e) leave.
        ``"least_likely"`` (authors' code): the K expert states whose expert action the actor finds least
        likely, paired with the actor's mean action; past capacity the oldest leave."""
        if self.cfg.buffer_rule == "least_likely":
            obs_all, act_all = data.expert["observations"], data.expert["actions"]
            k = len(self.seeds)
            obs = obs_all.expand(k, *obs_all.shape)
            log_p = self.actor.log_prob(obs, act_all.expand(k, *act_all.shape))
            self.buffer.add(obs, self.actor.mode(obs), -log_p, self.cfg.violation_k)
            self.buffer.keep_newest()
            return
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
        use_violation = cfg.use_violation_buffer and len(self.buffer) > 0
        if use_violation:
            obs_v, act_v = self.buffer.sample(n, self.batch_gens)
        else:
            obs_v, act_v = obs_e, act_e
        with torch.no_grad():
            dr_e = self.q_target(obs_e, act_e) - self.v(obs_e)
            dr_v = self.q_target(obs_v, act_v) - self.v(obs_v)
            vc_e, vc_v = self.vc(obs_e), self.vc(obs_v)
        qc_e, qc_v = self.qc(obs_e, act_e), self.qc(obs_v, act_v)
        qc_loss = cfg.gap_weight * behavioural_gap_loss(
            dr_e, qc_e - vc_e, dr_v, qc_v - vc_v, cfg.alpha, cfg.sparsity, use_violation, cfg.expert_clip,
            cfg.violation_cost_clip, cfg.violation_alpha)
        if cfg.cost_anchor:
            # without an anchor Q^c and V^c can rise together (a shift b of Q^c moves delta^c by (1 - gamma) b)
            qc_loss = qc_loss + cfg.cost_anchor * qc_e.pow(2).mean(-1).sum()
        if cfg.violation_l2 and use_violation:
            qc_loss = qc_loss + cfg.violation_l2 * qc_v.pow(2).mean(-1).sum()
        qc_loss = qc_loss + cfg.l1 * l1_penalty(self.qc)
        self.qc_opt.zero_grad(set_to_none=True)
        qc_loss.backward()
        self.qc_opt.step()
        with torch.no_grad():
            q_cost = self.qc(batch["observations"], batch["actions"])
        v_next = self.vc(batch["next_observations"])
        if cfg.cost_value == "hinge":
            vc_loss = hinge_cost_value_loss(v_next, q_cost, batch["terminals"], self.vc(obs_e), cfg.gamma,
                                            cfg.vc_next_weight, cfg.vc_expert_anchor)
        else:
            vc_loss = cost_value_loss(v_next, q_cost, cfg.gamma, cfg.vc_expectile)
        vc_loss = vc_loss + cfg.l1 * l1_penalty(self.vc)
        self.vc_opt.zero_grad(set_to_none=True)
        vc_loss.backward()
        self.vc_opt.step()
        for sched in self.cost_schedulers:
            sched.step()
        return {"qc_loss": qc_loss.item() / len(self.seeds), "vc_loss": vc_loss.item() / len(self.seeds)}

    # ------------------------------------------------------------------ reward side and actor
    def warmup_weight(self, batch: dict) -> torch.Tensor:
        """Line 2's actor weight: the method's own with nothing flagged, or f-DVL's exp(T (Q - V))."""
        adv = self.reward_advantage(batch)
        if self.cfg.warmup_actor == "exp":
            return torch.clamp(torch.exp(self.cfg.awr_temperature * adv), max=self.cfg.awr_clip)
        return self.weight_of(adv)

    def masked_weight(self, batch: dict, dc: torch.Tensor) -> torch.Tensor:
        """Line 9: 1{delta^c <= 0} w(delta^r); under ``flagged_moves="penalised"`` w(delta^r - (delta^c)_+)."""
        adv = self.reward_advantage(batch)
        if self.cfg.flagged_moves == "penalised":
            return self.weight_of(adv - torch.clamp(dc, min=0.0))
        return self.weight_of(adv) * (dc <= 0).float()

    def actor_weight(self, batch: dict, mask: torch.Tensor | None = None) -> torch.Tensor:
        """The actor weight after the warm-up (``mask`` given: 1{delta^c <= 0} of the batch, else measured)."""
        dc = self.reward_side_cost(batch)
        if mask is not None and self.cfg.flagged_moves != "penalised":
            return self.weight_of(self.reward_advantage(batch)) * mask
        return self.masked_weight(batch, dc)

    def update_reward_side(self, batch: dict, dc: torch.Tensor, data: OfflineData) -> dict:
        """Lines 5-6 with the learned cost acting as ``flagged_moves`` says."""
        mask = (dc <= 0).float()
        mode = self.cfg.flagged_moves
        if mode == "absorbing":
            floor = reward_floor(data.min_reward * self.reward_scale(data), self.cfg.gamma)
            return self.update_reward(absorb_flagged_moves(batch, mask, floor))
        if mode == "penalised":
            return self.update_reward(batch, penalty=torch.clamp(dc, min=0.0))
        return self.update_reward(batch, mask, mask_value_term=mode == "dropped")

    def update(self, data: OfflineData) -> dict:
        with autocast(self.cfg.precision, self.device):
            return self._update(data)

    def _update(self, data: OfflineData) -> dict:
        expert, batch = data.mixed(self.cfg.batch_size, self.batch_gens)
        batch = self.scaled(batch, data)
        if self.step < self.cfg.warmup_steps:           # line 2: offline-RL warm-up
            out = self.update_reward(batch)
            out.update(self.update_actor(batch, self.warmup_weight(batch)))
            self._tick()
            return out
        if self.cfg.use_violation_buffer and (self.step - self.cfg.warmup_steps) % self.cfg.refresh_every == 0:
            self.refresh_buffer(data)                    # line 4
        dc = self.reward_side_cost(batch)
        out = self.update_reward_side(batch, dc, data)   # lines 5-6
        out.update(self.update_cost(expert, batch))      # lines 7-8
        out.update(self.update_actor(batch, self.masked_weight(batch, dc)))   # line 9
        out["unmasked_fraction"] = float((dc <= 0).float().mean())
        self._tick()
        return out

    @torch.no_grad()
    def diagnostics(self, data: OfflineData) -> dict:
        """Per seed, on fixed samples of the data: ``expert_flagged_share`` (expert moves with delta^c > 0),
        ``batch_flagged_share`` (moves of a half/half batch with delta^c > 0) and ``actor_weight_mass`` (mean of
        line 9's weight). Most expert moves flagged, or a mass near 0, mark a degenerate run
        (``bench.measure.seed_scores``). delta^c is the one the reward side reads (``reward_side_cost``)."""
        k = len(self.seeds)
        expert, sub = data.diagnostic_batch("expert", k), data.diagnostic_batch("suboptimal", k)
        batch = self.scaled({key: torch.cat([expert[key], sub[key]], dim=1) for key in expert}, data)
        flagged_e = (self.reward_side_cost(expert) > 0).float()
        dc = self.reward_side_cost(batch)
        warm = self.step <= self.cfg.warmup_steps
        weight = self.warmup_weight(batch) if warm else self.masked_weight(batch, dc)
        return {"expert_flagged_share": flagged_e.mean(-1).tolist(),
                "batch_flagged_share": (dc > 0).float().mean(-1).tolist(),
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


# the paper's ablations (Sec 6: "w/o S" removes the clips of Eq 12 / 14, "w/o A" the violation buffer)
IDVE_WO_S = IDVEConfig(sparsity=False)
IDVE_WO_A = IDVEConfig(use_violation_buffer=False)

# The authors' code (quangr/IDVE icrl/benchmark/dualicrl_sm.py with the flags of its mujoco_exp.txt: --lamb 0.8
# (0.75 Ant) --anti-cof 0 --l1-ratio 0.99 --reg-cof 0.02 --use-q False --stable-update False), DEVIATIONS row 51.
IDVE_CODE = IDVEConfig(
    actor_weight="exp", awr_temperature=10.0, awr_clip=100.0, value_conjugate="relu", twin_q=False,
    value_layer_norm=False, log_std_min=-20.0, log_std_max=-5.0, l1=0.0,
    expert_clip=False, violation_cost_clip=False, violation_alpha=0.0, buffer_rule="least_likely",
    buffer_size=1_000_000, refresh_every=2_000, zero_init_cost=False, gap_weight=0.99, violation_l2=0.01,
    cost_anchor=0.02, cost_value="hinge", cost_advantage_form="next_value", flagged_moves="penalised")

# Our continuous IDVE up to issue 11 (rows 23, 24, 28, 29): the absorbing floor, an expert anchor of weight 1,
# the expectile V^c, delta^c unclipped in the violation term, f-DVL's exp(3 adv) actor in the warm-up.
IDVE_FLOOR = IDVEConfig(
    violation_cost_clip=False, zero_init_cost=False, cost_anchor=1.0, cost_value="expectile",
    flagged_moves="absorbing", warmup_actor="exp")
