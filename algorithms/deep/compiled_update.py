"""One compiled whole update of f-DVL or IDVE (any of its configurations): the losses, their gradients and the Adam
steps of every network in one ``torch.compile`` graph, opt in (``compile_update(agent)``).

The eager update runs a few hundred small kernels and as many Python calls; on small networks (the ``quick``
profile's 2x64) that overhead is the whole cost. Here the batch is drawn eagerly, from the same generators in the
same order as ``agent.update`` draws it (the violation buffer's sample and refresh too), then one graph runs the
rest, in the eager update's order: the reward side (Q^r, then V^r on the updated Q^r's targets, the Polyak step),
the cost side (Q^c, then V^c) and the actor. The maths is the agent's own: the loss functions of ``fdvl`` / ``idve``
and the agent's methods for the weights and advantages; the order of the steps mirrors ``FDVL.update_reward`` and
``IDVE.update_cost``, and ``tests/test_compiled_update.py`` holds the two paths together update for update.

Adam is written out (the default ``torch.optim.Adam``: no weight decay, no amsgrad) on the optimisers' own state
tensors, so a checkpoint of a compiled agent loads into an eager one and back. Learning rates, lambda, alpha, the
temperatures and the other float hyper-parameters are tensors: another value (a sweep) reuses the compiled graph.
The floating-point order differs from eager's (fused loops): the paths agree to rounding, not bit for bit, which is
why a run record says which update it used.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from algorithms.deep.common import l1_penalty
from algorithms.deep.fdvl import FDVL, dual_value_loss, q_td_loss, weighted_log_likelihood_loss
from algorithms.deep.idve import (
    IDVE,
    absorb_flagged_moves,
    behavioural_gap_loss,
    cost_value_loss,
    hinge_cost_value_loss,
    reward_floor,
)

# the float fields of the configs that enter the graph as tensors (those of them a config has); vc_expectile stays a
# number (``cost_value_loss`` fills a tensor with it) and so does the absorbing floor (a property of the data)
TENSOR_FIELDS = ("lam", "gamma", "tau", "l1", "awr_temperature", "awr_clip", "alpha", "violation_alpha",
                 "gap_weight", "violation_l2", "cost_anchor", "vc_next_weight", "vc_expert_anchor")


class AdamSlots:
    """One optimiser's parameters and its Adam state (``exp_avg``, ``exp_avg_sq``, ``step``), created as
    ``torch.optim.Adam`` creates them, so that its ``state_dict`` stays the optimiser's. The graph gets them as
    arguments (``tensors()``, read again at every update: a ``load_state_dict`` replaces them)."""

    def __init__(self, opt: torch.optim.Optimizer):
        if len(opt.param_groups) != 1:
            raise ValueError("compiled update: one parameter group per optimiser")
        group = opt.param_groups[0]
        if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
            raise ValueError("compiled update: plain Adam only (no weight decay, amsgrad or maximize)")
        self.opt = opt
        self.betas, self.eps = tuple(group["betas"]), float(group["eps"])
        self.lr = torch.tensor(float(group["lr"]), dtype=torch.float64, device=group["params"][0].device)
        opt._opt_called = True      # its steps are taken here: the schedulers' "step before optimizer.step" check

    def tensors(self) -> tuple:
        """(params, exp_avgs, exp_avg_sqs, steps, lr) of this update, the lr the scheduler's now."""
        params = list(self.opt.param_groups[0]["params"])
        for p in params:
            state = self.opt.state[p]
            if not state:
                state["step"] = torch.tensor(0.0)
                state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        self.lr.fill_(self.opt.param_groups[0]["lr"])
        states = [self.opt.state[p] for p in params]
        return (params, [st["exp_avg"] for st in states], [st["exp_avg_sq"] for st in states],
                [st["step"] for st in states], self.lr)

    def step(self, loss: torch.Tensor, tensors: tuple) -> None:
        """Adam's step on ``loss`` (traced into the graph), on ``tensors()``."""
        params, exp_avgs, exp_avg_sqs, steps, lr = tensors
        grads = torch.autograd.grad(loss, params)
        b1, b2 = self.betas
        with torch.no_grad():
            for p, g, m, v, step in zip(params, grads, exp_avgs, exp_avg_sqs, steps):
                step.add_(1.0)
                m.lerp_(g, 1.0 - b1)
                v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
                # the bias corrections in float64 as torch.optim.Adam takes them (1 - 0.999 ** t loses digits in fp32)
                t = step.double()
                denom = v.sqrt() / (1.0 - b2 ** t).sqrt().float() + self.eps
                p.sub_((lr / (1.0 - b1 ** t)).float() * m / denom)


def soft_update_t(target: torch.nn.Module, source: torch.nn.Module, tau: torch.Tensor) -> None:
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.lerp_(s, tau)


class CompiledUpdate:
    """``agent.update`` as one compiled graph per phase (f-DVL: one; IDVE: the warm-up and the main update, each
    with and without a violation sample). Call it as ``agent.update`` is called: ``update(data) -> losses``."""

    def __init__(self, agent: FDVL, backend="inductor"):
        if not isinstance(agent, FDVL):
            raise ValueError(f"compiled update: f-DVL and IDVE agents only, not {type(agent).__name__}")
        if agent.cfg.precision != "fp32":
            raise ValueError(f"compiled update: precision 'fp32' only, not {agent.cfg.precision!r}")
        self.agent, self.cfg = agent, agent.cfg
        device = agent.device
        # float64 0-d tensors: an fp32 tensor meets each as it meets the Python float (the same rounding); where the
        # other side is 0-d too (a summed loss) the graph takes ``.float()`` of it, or the loss would turn float64
        floats = {name: torch.tensor(float(getattr(agent.cfg, name)), dtype=torch.float64, device=device)
                  for name in TENSOR_FIELDS if getattr(agent.cfg, name, None) is not None}
        self.tensor_cfg = replace(agent.cfg, **floats)   # what the agent's methods read inside the graph
        self.slots = {name: AdamSlots(opt) for name, opt in agent.optimizers().items()}
        self._graph = torch.compile(self._update_graph, backend=backend, fullgraph=True, dynamic=False)

    # ------------------------------------------------------------------ the graph
    def _reward(self, adam: dict, batch: dict, mask=None, mask_value_term: bool = True, penalty=None):
        """``FDVL.update_reward`` with the compiled Adam: Q^r, then V^r on the targets, then the Polyak step."""
        a, c = self.agent, self.tensor_cfg
        obs, act = batch["observations"], batch["actions"]
        with torch.no_grad():
            v_next = a.v(batch["next_observations"])
        q_loss = q_td_loss(a.q1(obs, act), batch["rewards"], batch["terminals"], v_next, c.gamma)
        q_loss = q_loss + c.l1.float() * l1_penalty(a.q1)
        if a.q2 is not None:
            q_loss = (q_loss + q_td_loss(a.q2(obs, act), batch["rewards"], batch["terminals"], v_next, c.gamma)
                      + c.l1.float() * l1_penalty(a.q2))
        self.slots["q_opt"].step(q_loss, adam["q_opt"])
        with torch.no_grad():
            qt = a.q_target(obs, act)
        v_loss = dual_value_loss(qt, a.v(obs), c.lam, mask, mask_value_term, c.value_conjugate,
                                 penalty) + c.l1.float() * l1_penalty(a.v)
        self.slots["v_opt"].step(v_loss, adam["v_opt"])
        soft_update_t(a.q1_target, a.q1, c.tau)
        if a.q2 is not None:
            soft_update_t(a.q2_target, a.q2, c.tau)
        return [q_loss.detach(), v_loss.detach()]

    def _cost(self, adam: dict, expert: dict, batch: dict, obs_v, act_v, use_violation: bool):
        """``IDVE.update_cost`` on the violation sample drawn before the graph (the expert half where none)."""
        a, c = self.agent, self.tensor_cfg
        obs_e, act_e = expert["observations"], expert["actions"]
        with torch.no_grad():
            dr_e = a.q_target(obs_e, act_e) - a.v(obs_e)
            dr_v = a.q_target(obs_v, act_v) - a.v(obs_v)
            vc_e, vc_v = a.vc(obs_e), a.vc(obs_v)
        qc_e, qc_v = a.qc(obs_e, act_e), a.qc(obs_v, act_v)
        qc_loss = c.gap_weight.float() * behavioural_gap_loss(
            dr_e, qc_e - vc_e, dr_v, qc_v - vc_v, c.alpha, c.sparsity, use_violation, c.expert_clip,
            c.violation_cost_clip, c.violation_alpha)
        if self.cfg.cost_anchor:
            qc_loss = qc_loss + c.cost_anchor.float() * qc_e.pow(2).mean(-1).sum()
        if self.cfg.violation_l2 and use_violation:
            qc_loss = qc_loss + c.violation_l2.float() * qc_v.pow(2).mean(-1).sum()
        qc_loss = qc_loss + c.l1.float() * l1_penalty(a.qc)
        self.slots["qc_opt"].step(qc_loss, adam["qc_opt"])
        with torch.no_grad():
            q_cost = a.qc(batch["observations"], batch["actions"])
        v_next = a.vc(batch["next_observations"])
        if c.cost_value == "hinge":
            vc_loss = hinge_cost_value_loss(v_next, q_cost, batch["terminals"], a.vc(obs_e), c.gamma,
                                            c.vc_next_weight, c.vc_expert_anchor)
        else:
            vc_loss = cost_value_loss(v_next, q_cost, c.gamma, c.vc_expectile)
        vc_loss = vc_loss + c.l1.float() * l1_penalty(a.vc)
        self.slots["vc_opt"].step(vc_loss, adam["vc_opt"])
        return [qc_loss.detach(), vc_loss.detach()]

    def _actor(self, adam: dict, batch: dict, weight: torch.Tensor) -> torch.Tensor:
        loss = weighted_log_likelihood_loss(self.agent.actor.log_prob(batch["observations"], batch["actions"]),
                                            weight)
        self.slots["pi_opt"].step(loss, adam["pi_opt"])
        return loss.detach()

    def _update_graph(self, adam: dict, phase: str, batch: dict, expert: dict, obs_v, act_v, floor: float):
        a = self.agent
        if phase == "fdvl":
            losses = self._reward(adam, batch)
            return torch.stack([*losses, self._actor(adam, batch, a.actor_weight(batch))])
        if phase == "warmup":
            losses = self._reward(adam, batch)
            return torch.stack([*losses, self._actor(adam, batch, a.warmup_weight(batch))])
        use_violation = phase == "main_violation"
        dc = a.reward_side_cost(batch)
        mask = (dc <= 0).float()
        mode = self.cfg.flagged_moves
        if mode == "absorbing":
            losses = self._reward(adam, absorb_flagged_moves(batch, mask, floor))
        elif mode == "penalised":
            losses = self._reward(adam, batch, penalty=torch.clamp(dc, min=0.0))
        else:
            losses = self._reward(adam, batch, mask, mask_value_term=mode == "dropped")
        losses += self._cost(adam, expert, batch, obs_v, act_v, use_violation)
        losses.append(self._actor(adam, batch, a.masked_weight(batch, dc)))
        return torch.stack([*losses, mask.mean()])

    # ------------------------------------------------------------------ one update
    def __call__(self, data) -> dict:
        a, cfg = self.agent, self.cfg
        expert, batch = data.mixed(cfg.batch_size, a.batch_gens)
        batch = a.scaled(batch, data)
        obs_v = act_v = None
        floor = 0.0
        if not isinstance(a, IDVE):
            phase, names = "fdvl", ("q_loss", "v_loss", "actor_loss")
        elif a.step < cfg.warmup_steps:
            phase, names = "warmup", ("q_loss", "v_loss", "actor_loss")
        else:
            if cfg.use_violation_buffer and (a.step - cfg.warmup_steps) % cfg.refresh_every == 0:
                a.refresh_buffer(data)
            use_violation = cfg.use_violation_buffer and len(a.buffer) > 0
            if use_violation:
                obs_v, act_v = a.buffer.sample(expert["observations"].shape[1], a.batch_gens)
            else:
                obs_v, act_v = expert["observations"], expert["actions"]
            if cfg.flagged_moves == "absorbing":
                floor = reward_floor(data.min_reward * a.reward_scale(data), cfg.gamma)
            phase = "main_violation" if use_violation else "main"
            names = ("q_loss", "v_loss", "qc_loss", "vc_loss", "actor_loss", "unmasked_fraction")
        adam = {name: slot.tensors() for name, slot in self.slots.items()}
        saved, a.cfg = a.cfg, self.tensor_cfg
        try:
            # autograd.grad traced into the graph; one cache entry per configuration (its strings and flags)
            with torch._dynamo.config.patch(trace_autograd_ops=True, recompile_limit=64):
                values = self._graph(adam, phase, batch, expert, obs_v, act_v, floor).tolist()
        finally:
            a.cfg = saved
        k = len(a.seeds)
        out = {name: v if name == "unmasked_fraction" else v / k for name, v in zip(names, values)}
        if phase.startswith("main"):
            for sched in a.cost_schedulers:
                sched.step()
        a._tick()
        return out


def compile_update(agent: FDVL, backend="inductor") -> FDVL:
    """The agent with its ``update`` replaced by the compiled whole update (``CompiledUpdate``); returns it.
    ``backend``: torch.compile's (``"eager"`` traces the same graph without generating code: the tests' quick
    check of the graph's maths)."""
    agent.update = CompiledUpdate(agent, backend)
    return agent
