"""IDVE as the authors' code runs it (quangr/IDVE ``icrl/benchmark/dualicrl_sm.py``, the flags of its
``mujoco_exp.txt``): the losses of ``algorithms.deep.idve`` under ``IDVE_CODE``, scheduled and wired as the code
does (``../shared/reference/authors-code-check.md``, "Differences that remain"). Each difference is a field of
``IDVECodeConfig``, so that each can be measured alone; with all of them off this is ``IDVE`` under the same config
update for update (``tests/test_baselines_as_coded.py``):

- ``block_updates``: ``update_period`` cost updates, then as many reward and actor updates, each on its own batch
  (the code's main loop); 0: one of each per step on one shared batch (``IDVE``);
- ``warmup_with_cost``: the warm-up runs the reward step with the untrained cost term inside y (the code's 10k
  ``reward_train_step``); off: no cost term in the warm-up;
- ``init_from_reward``: Q^c starts as Q^r and V^c as V^r (the code reuses one PRNG key; in our sign, costs >= 0,
  their negatives), and the actor's hidden layers as V^r's;
- ``expert_qc_done``: ``(1 - done)`` on the expert Q^c of the cost-Q loss;
- ``online_qr_in_cost``: the cost-Q loss's delta^r from the online Q^r (off: the target Q^r);
- ``qc_target_in_vc``: the V^c loss reads a Polyak (``tau``) target of Q^c (off: the online Q^c);
- ``polyak_after_actor``: the reward side's Polyak step comes after the actor's, whose weight reads the target Q^r
  before it (``reward_train_step``); off: after V^r's update (``FDVL.update_reward``);
- ``first_refresh``: the violation buffer is refreshed after the warm-up and after ``first_refresh``,
  ``first_refresh + refresh_every``, ... cost updates (the code, whose period is 2,000: 1k, 3k, 5k ...; a profile's
  ``refresh_every`` applies: the standard one's 1,000 refreshes after every block); None: every ``refresh_every``;
- ``lr_schedule="onecycle"``: optax's ``linear_onecycle_schedule(onecycle_steps, lr)`` on every network (Q^r,
  V^r, the actor, Q^c, V^c), each counting its own updates (the code); default "linear" (ours: at 20k of the
  paper's 1M updates the one-cycle rate is still ~1.2e-5 to 3.1e-5, summing to ~0.43 against ~3 for the linear
  decay: DEVIATIONS).

A block of cost updates runs inside one ``update`` call (the first of its block), so that ``step`` counts reward
updates: a run of N steps with a warm-up of W makes N reward and N - W cost updates (the code: W + T and T), the last
block cut to the steps left of ``total_steps``.

``update_cost`` and the interleaved step restate ``IDVE``'s with the code's wiring instead of adding hooks to
``idve.py``: an edit there would stale every IDVE-family record (``core.code_hash``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import torch

from algorithms.deep.common import OfflineData, l1_penalty, soft_update
from algorithms.deep.idve import IDVE, IDVEConfig, behavioural_gap_loss, cost_value_loss, hinge_cost_value_loss

LR_SCHEDULES = ("linear", "onecycle")


@dataclass(frozen=True)
class IDVECodeConfig(IDVEConfig):
    """``IDVEConfig`` and the fields of the code's schedule and wiring (module docstring); ``IDVE_CODE`` holds the
    code's values of both."""

    block_updates: int = 1_000
    warmup_with_cost: bool = True
    init_from_reward: bool = True
    expert_qc_done: bool = True
    online_qr_in_cost: bool = True
    qc_target_in_vc: bool = True
    polyak_after_actor: bool = True
    first_refresh: int | None = 1_000
    lr_schedule: str = "linear"
    onecycle_steps: int = 1_000_000

    def __post_init__(self):
        super().__post_init__()
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule={self.lr_schedule!r}: use one of {', '.join(map(repr, LR_SCHEDULES))}")
        if self.block_updates < 0:
            raise ValueError(f"block_updates={self.block_updates}: use 0 (one of each per step) or more")
        if self.first_refresh is not None and self.first_refresh < 1:
            raise ValueError(f"first_refresh={self.first_refresh}: use a positive count or None")


def onecycle_factor(step: int, total: int) -> float:
    """optax.linear_onecycle_schedule's value over its peak: 1/25 at 0, 1 at 0.3 T, 1/25 at 0.85 T, 1/25e4 at T
    (linear between), then constant."""
    points = [(0, 1 / 25), (int(0.3 * total), 1.0), (int(0.85 * total), 1 / 25), (total, 1 / 25e4)]
    for (s0, f0), (s1, f1) in zip(points, points[1:]):
        if step < s1:
            return f0 + (f1 - f0) * (step - s0) / max(1, s1 - s0)
    return points[-1][1]


def onecycle(optimizer: torch.optim.Optimizer, total: int) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: onecycle_factor(step, total))


class IDVECode(IDVE):
    name = "idve_code"

    def __init__(self, config: IDVECodeConfig, obs_dim: int, act_dim: int, seeds: list[int], device: torch.device):
        super().__init__(config, obs_dim, act_dim, seeds, device)
        if config.init_from_reward:
            self._start_from_reward()
        self.qc_target = copy.deepcopy(self.qc) if config.qc_target_in_vc else None
        if config.lr_schedule == "onecycle":
            total = config.onecycle_steps
            self.schedulers = [onecycle(o, total) for o in (self.q_opt, self.v_opt, self.pi_opt)]
            self.cost_schedulers = [onecycle(o, total) for o in (self.qc_opt, self.vc_opt)]
        # ``update_reward`` under ``polyak_after_actor``: the same config with the targets held still (tau 0)
        self._targets_still = replace(config, tau=0.0)
        self.cost_updates = 0
        self.last_cost_losses: dict = {}

    @torch.no_grad()
    def _start_from_reward(self) -> None:
        """Q^c = -Q^r and V^c = -V^r (the code's cost networks equal its reward ones; its costs are <= 0, ours
        >= 0), and the actor's hidden layers equal to V^r's."""
        for cost, reward in ((self.qc, self.q1), (self.vc, self.v)):
            cost.load_state_dict(reward.state_dict())
            cost.net.out.weight.neg_()
            cost.net.out.bias.neg_()
        for mine, theirs in zip(self.actor.net.hidden, self.v.net.hidden):
            mine.load_state_dict(theirs.state_dict())

    # ------------------------------------------------------------------ cost side
    def reward_q(self, obs, act) -> torch.Tensor:
        """The Q^r that the cost-Q loss's delta^r reads: the online one (the code) or the target."""
        if not self.cfg.online_qr_in_cost:
            return self.q_target(obs, act)
        return self.q1(obs, act) if self.q2 is None else torch.min(self.q1(obs, act), self.q2(obs, act))

    def due_refresh(self) -> bool:
        """Whether the buffer is refreshed before this cost update (``first_refresh``; None: IDVE's rule)."""
        c, every = self.cost_updates, self.cfg.refresh_every
        first = self.cfg.first_refresh
        if first is None:
            return c % every == 0
        return c == 0 or (c >= first and (c - first) % every == 0)

    def update_cost(self, expert: dict, batch: dict) -> dict:
        """``IDVE.update_cost`` (Eq 14 with the code's terms, then line 8's hinge) with the code's wiring: delta^r
        from ``reward_q``, ``(1 - done)`` on the expert Q^c, V^c's loss reading the Q^c target (then Polyak)."""
        cfg = self.cfg
        obs_e, act_e = expert["observations"], expert["actions"]
        n = obs_e.shape[1]
        use_violation = cfg.use_violation_buffer and len(self.buffer) > 0
        if use_violation:
            obs_v, act_v = self.buffer.sample(n, self.batch_gens)
        else:
            obs_v, act_v = obs_e, act_e
        with torch.no_grad():
            dr_e = self.reward_q(obs_e, act_e) - self.v(obs_e)
            dr_v = self.reward_q(obs_v, act_v) - self.v(obs_v)
            vc_e, vc_v = self.vc(obs_e), self.vc(obs_v)
        qc_e, qc_v = self.qc(obs_e, act_e), self.qc(obs_v, act_v)
        if cfg.expert_qc_done:
            qc_e = (1.0 - expert["terminals"]) * qc_e
        qc_loss = cfg.gap_weight * behavioural_gap_loss(
            dr_e, qc_e - vc_e, dr_v, qc_v - vc_v, cfg.alpha, cfg.sparsity, use_violation, cfg.expert_clip,
            cfg.violation_cost_clip, cfg.violation_alpha)
        if cfg.cost_anchor:
            qc_loss = qc_loss + cfg.cost_anchor * qc_e.pow(2).mean(-1).sum()
        if cfg.violation_l2 and use_violation:
            qc_loss = qc_loss + cfg.violation_l2 * qc_v.pow(2).mean(-1).sum()
        qc_loss = qc_loss + cfg.l1 * l1_penalty(self.qc)
        self.qc_opt.zero_grad(set_to_none=True)
        qc_loss.backward()
        self.qc_opt.step()
        with torch.no_grad():
            # the target before this update's Polyak step (the code's order: Q^c, V^c, then the target)
            q_net = self.qc_target if self.qc_target is not None else self.qc
            q_cost = q_net(batch["observations"], batch["actions"])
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
        if self.qc_target is not None:
            soft_update(self.qc_target, self.qc, cfg.tau)
        for sched in self.cost_schedulers:
            sched.step()
        return {"qc_loss": qc_loss.item() / len(self.seeds), "vc_loss": vc_loss.item() / len(self.seeds)}

    def cost_step(self, data: OfflineData, expert: dict, batch: dict) -> dict:
        """One cost update (lines 4 and 7-8): the refresh where it is due, then ``update_cost``."""
        if self.cfg.use_violation_buffer and self.due_refresh():
            self.refresh_buffer(data)
        self.last_cost_losses = self.update_cost(expert, batch)
        self.cost_updates += 1
        return self.last_cost_losses

    # ------------------------------------------------------------------ reward side and actor
    def update_reward(self, batch: dict, mask=None, mask_value_term: bool = True, penalty=None) -> dict:
        """``FDVL.update_reward`` (Q^r, then V^r); under ``polyak_after_actor`` its targets wait for ``_tick``."""
        if not self.cfg.polyak_after_actor:
            return super().update_reward(batch, mask, mask_value_term, penalty)
        cfg, self.cfg = self.cfg, self._targets_still
        try:
            return super().update_reward(batch, mask, mask_value_term, penalty)
        finally:
            self.cfg = cfg

    def _tick(self):
        if self.cfg.polyak_after_actor:         # after the actor's step, which read the targets before it
            soft_update(self.q1_target, self.q1, self.cfg.tau)
            if self.q2 is not None:
                soft_update(self.q2_target, self.q2, self.cfg.tau)
        super()._tick()

    def warmup_weight(self, batch: dict) -> torch.Tensor:
        if self.cfg.warmup_with_cost:
            return self.masked_weight(batch, self.reward_side_cost(batch))
        return super().warmup_weight(batch)

    def reward_step(self, batch: dict, data: OfflineData, warm: bool) -> dict:
        """Lines 5-6 and 9 with the learned cost (the warm-up's without it unless ``warmup_with_cost``)."""
        if warm and not self.cfg.warmup_with_cost:
            out = self.update_reward(batch)
            out.update(self.update_actor(batch, self.warmup_weight(batch)))
            return out
        dc = self.reward_side_cost(batch)
        out = self.update_reward_side(batch, dc, data)
        out.update(self.update_actor(batch, self.masked_weight(batch, dc)))
        out["unmasked_fraction"] = float((dc <= 0).float().mean())
        return out

    def _update(self, data: OfflineData) -> dict:
        cfg = self.cfg
        warm = self.step < cfg.warmup_steps
        if cfg.block_updates > 0:
            if not warm and (self.step - cfg.warmup_steps) % cfg.block_updates == 0:
                # the cost block, each update on its own batch; the last one no longer than the steps left
                for _ in range(min(cfg.block_updates, max(1, cfg.total_steps - self.step))):
                    expert, batch = data.mixed(cfg.batch_size, self.batch_gens)
                    self.cost_step(data, expert, self.scaled(batch, data))
            _, batch = data.mixed(cfg.batch_size, self.batch_gens)
            out = {**self.last_cost_losses, **self.reward_step(self.scaled(batch, data), data, warm)}
        else:                                               # IDVE's order on one shared batch
            expert, batch = data.mixed(cfg.batch_size, self.batch_gens)
            batch = self.scaled(batch, data)
            if warm:
                out = self.reward_step(batch, data, warm)
            else:
                dc = self.reward_side_cost(batch)
                if cfg.use_violation_buffer and self.due_refresh():
                    self.refresh_buffer(data)
                out = self.update_reward_side(batch, dc, data)
                self.last_cost_losses = self.update_cost(expert, batch)
                self.cost_updates += 1
                out.update(self.last_cost_losses)
                out.update(self.update_actor(batch, self.masked_weight(batch, dc)))
                out["unmasked_fraction"] = float((dc <= 0).float().mean())
        self._tick()
        return out

    def modules(self) -> dict:
        return {**super().modules(), **({"qc_target": self.qc_target} if self.qc_target is not None else {})}

    def extra_state(self) -> dict:
        return {**super().extra_state(), "cost_updates": self.cost_updates,
                "last_cost_losses": dict(self.last_cost_losses)}

    def load_extra_state(self, state: dict) -> None:
        super().load_extra_state(state)
        self.cost_updates = int(state.get("cost_updates", 0))
        self.last_cost_losses = dict(state.get("last_cost_losses", {}))


# The authors' code (quangr/IDVE icrl/benchmark/dualicrl_sm.py with the flags of its mujoco_exp.txt: --lamb 0.8
# (0.75 Ant) --anti-cof 0 --l1-ratio 0.99 --reg-cof 0.02 --use-q False --stable-update False, update-period 1000),
# DEVIATIONS row 51 and the rows of issue 29: its losses (``IDVE_CODE`` of version 1) and its schedule and wiring.
IDVE_CODE = IDVECodeConfig(
    actor_weight="exp", awr_temperature=10.0, awr_clip=100.0, value_conjugate="relu", twin_q=False,
    value_layer_norm=False, log_std_min=-20.0, log_std_max=-5.0, l1=0.0,
    expert_clip=False, violation_cost_clip=False, violation_alpha=0.0, buffer_rule="least_likely",
    buffer_size=1_000_000, refresh_every=2_000, zero_init_cost=False, gap_weight=0.99, violation_l2=0.01,
    cost_anchor=0.02, cost_value="hinge", cost_advantage_form="next_value", flagged_moves="penalised")

# every field of the schedule and wiring off: version 1's ``idve_code`` (``IDVE`` under idve.IDVE_CODE)
IDVE_CODE_V1 = IDVECodeConfig(**{**IDVE_CODE.to_dict(), "hidden": tuple(IDVE_CODE.hidden), "block_updates": 0,
                                 "warmup_with_cost": False, "init_from_reward": False, "expert_qc_done": False,
                                 "online_qr_in_cost": False, "qc_target_in_vc": False, "polyak_after_actor": False,
                                 "first_refresh": None})
