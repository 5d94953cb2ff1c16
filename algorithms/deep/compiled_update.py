"""One compiled whole update of f-DVL or IDVE (any of its configurations): the losses, their gradients and the Adam
steps of every network in one ``torch.compile`` graph, opt in (``compile_update(agent)``).

The eager update runs a few hundred small kernels and as many Python calls; on small networks (the ``quick``
profile's 2x64) that overhead is the whole cost. Here the batch is drawn eagerly, from the same generators in the
same order as ``agent.update`` draws it (the violation buffer's sample and refresh too), then one graph runs the
rest, in the eager update's order: the reward side (Q^r, then V^r on the updated Q^r's targets, the Polyak step),
the cost side (Q^c, then V^c) and the actor. The maths is the agent's own: the loss functions of ``fdvl`` / ``idve``
and the agent's methods for the weights and advantages; the order of the steps mirrors ``FDVL.update_reward`` and
``IDVE.update_cost``, and ``tests/test_compiled_update.py`` holds the two paths together update for update.

The fused graph (``fused=True``, the default) computes the same functions with fewer, larger products: the twin
Q^r networks (and their targets) stacked along the seed axis, one product a layer; one network at several inputs
as one product over all their rows (V^c before its step at every state the update reads it at; delta^r after the
reward side once at the batch and the violation sample, the expert half being the batch's first half); the target
Q^r networks and Q^c at the batch in one product where their shapes agree; each layer's bias added after its
product and the scalar output layer as a fused multiply-sum. Its batches are drawn by ``Batches`` (the same
indices from the same generators, one gather). It restates the agent methods in ``REPLACED_METHODS`` and the value
networks' forward; where a subclass has other ones it takes the unfused graph (``fused=False``), which calls them.

Adam is written out (the default ``torch.optim.Adam``: no weight decay, no amsgrad) on the optimisers' own state
tensors, so a checkpoint of a compiled agent loads into an eager one and back. Learning rates, lambda, alpha, the
temperatures and the other float hyper-parameters are tensors: another value (a sweep) reuses the compiled graph.
The floating-point order differs from eager's (fused loops): the paths agree to rounding, not bit for bit, which is
why a run record says which update it used.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from algorithms.deep.common import (
    OfflineData,
    StackedLayerNorm,
    StackedLinear,
    StackedMLP,
    StackedValue,
    l1_penalty,
    randint_per_seed,
)
from algorithms.deep.fdvl import FDVL, dual_value_loss, q_td_loss, weighted_log_likelihood_loss
from algorithms.deep.idve import (
    IDVE,
    ViolationBuffer,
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


# Both graphs restate FDVL's and IDVE's update as written (their steps, in order); the fused one also restates these
# agent methods and the value networks' forward. Where a subclass overrides one of them, or a value network is not
# exactly ours, the update takes the unfused graph, which calls the agent's own methods and networks for them.
REPLACED_METHODS = ("q_target", "reward_advantage", "actor_weight", "weight_of", "warmup_weight", "masked_weight",
                    "reward_side_cost", "cost_advantage", "update_reward", "update_cost", "_update", "update")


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


# ---------------------------------------------------------------- fewer, larger products (``fused=True``)
# The compiled update of the small networks is bound by its ~100 batched matrix products a step. These evaluate
# networks of one shape at one input as one stacked product a layer (the twin Q^r networks: the seeds of both along
# the stack axis), and one network at several inputs as one product over the rows of all of them. The values are
# the same functions of the same parameters, each row computed in a larger product: equal to rounding.

def joint_values(values: list[StackedValue], *xs: torch.Tensor) -> list[torch.Tensor]:
    """``[value(*xs) for value in values]`` ([K, B] each) in one stacked product a layer (networks of one shape).
    Each layer's bias is added after its product (``StackedLinear`` takes ``baddbmm``, whose bias the compiled code
    first copies into the output), and the scalar output layer is a product summed over the last hidden layer (a
    fused reduction, not a matrix-vector product)."""
    nets = [value.net for value in values]
    x = torch.cat(xs, dim=-1)
    k = x.shape[0]
    h = x if len(nets) == 1 else x.repeat(len(nets), 1, 1)

    def stacked(part):
        return part[0] if len(part) == 1 else torch.cat(part)

    for i in range(len(nets[0].hidden)):
        h = torch.bmm(h, stacked([n.hidden[i].weight for n in nets])) + stacked([n.hidden[i].bias for n in nets])
        if nets[0].norms is not None:
            h = (torch.nn.functional.layer_norm(h, h.shape[-1:]) * stacked([n.norms[i].weight for n in nets])
                 + stacked([n.norms[i].bias for n in nets]))
        h = torch.relu(h)
    w_out = stacked([n.out.weight for n in nets])            # [nK, hidden, 1]
    out = (h * w_out.transpose(1, 2)).sum(-1) + stacked([n.out.bias for n in nets]).squeeze(-1)
    return list(out.split(k))


def value_of(value: StackedValue, *xs: torch.Tensor) -> torch.Tensor:
    """``value(*xs)`` as :func:`joint_values` computes it."""
    return joint_values([value], *xs)[0]


def rows_of(values: list[StackedValue], parts: list[tuple]) -> list[list[torch.Tensor]]:
    """``values`` at each input of ``parts`` (tuples of [K, n_i, .] tensors) in one product over all their rows:
    ``out[j][i] = values[j](*parts[i])``."""
    sizes = [part[0].shape[1] for part in parts]
    xs = [torch.cat([part[i] for part in parts], dim=1) for i in range(len(parts[0]))]
    return [list(out.split(sizes, dim=1)) for out in joint_values(values, *xs)]


def same_shapes(values: list[StackedValue]) -> bool:
    """Whether :func:`joint_values` can stack these networks: the same parameter shapes, layer norms alike."""
    shapes = [[p.shape for p in value.parameters()] for value in values]
    return all(shape == shapes[0] for shape in shapes)


def twins(first, second) -> list:
    return [first] if second is None else [first, second]


class Batches:
    """``data.mixed`` and ``buffer.sample`` as the eager update draws them (the same indices from the same generators,
    in the same order), each batch gathered by one indexing of a table of every field of both parts (the eager
    sampler indexes each field of each part and concatenates them: a dozen small copies an update). The fields are
    views of the gathered rows. The table (a second copy of the data on its device) is rebuilt when ``data`` or one
    of its tensors is another object; an in-place edit of a data tensor is not seen."""

    def __init__(self):
        self._source: tuple = ()

    def _table(self, data: OfflineData) -> torch.Tensor:
        parts = (data.expert, data.suboptimal)
        source = (data, *(part[key] for part in parts for key in data.KEYS))
        if len(source) != len(self._source) or any(a is not b for a, b in zip(source, self._source)):
            flat = [[part[key].reshape(part[key].shape[0], -1) for key in data.KEYS] for part in parts]
            self._rows = torch.cat([torch.cat(fields, dim=1) for fields in flat])
            self._widths = [field.shape[1] for field in flat[0]]
            self._scalar = [parts[0][key].dim() == 1 for key in data.KEYS]
            self._n_expert = parts[0]["observations"].shape[0]
            self._n_other = parts[1]["observations"].shape[0]
            self._source = source
        return self._rows

    def mixed(self, data: OfflineData, batch_size: int, generators: list) -> tuple[dict, dict]:
        """``data.mixed(batch_size, generators)``: (the expert half, the whole batch)."""
        table = self._table(data)
        n = batch_size // 2
        idx_e = randint_per_seed(generators, self._n_expert, n, data.device)
        idx_o = randint_per_seed(generators, self._n_other, batch_size - n, data.device)
        rows = table[torch.cat([idx_e, idx_o + self._n_expert], dim=1)]
        batch = {}
        for key, field, scalar in zip(data.KEYS, rows.split(self._widths, dim=-1), self._scalar):
            batch[key] = field[..., 0] if scalar else field
        return {key: v[:, :n] for key, v in batch.items()}, batch

    @staticmethod
    def violation(buffer, n: int, generators: list) -> tuple[torch.Tensor, torch.Tensor]:
        """``buffer.sample(n, generators)``."""
        idx = randint_per_seed(generators, len(buffer), n, buffer.obs.device)
        seeds = torch.arange(idx.shape[0], device=idx.device)[:, None]
        return buffer.obs[seeds, idx], buffer.act[seeds, idx]


class CompiledUpdate:
    """``agent.update`` as one compiled graph per phase (f-DVL: one; IDVE: the warm-up and the main update, each
    with and without a violation sample). Call it as ``agent.update`` is called: ``update(data) -> losses``."""

    def __init__(self, agent: FDVL, backend="inductor", fused: bool = True):
        if not isinstance(agent, FDVL):
            raise ValueError(f"compiled update: f-DVL and IDVE agents only, not {type(agent).__name__}")
        if agent.cfg.precision != "fp32":
            raise ValueError(f"compiled update: precision 'fp32' only, not {agent.cfg.precision!r}")
        base = IDVE if isinstance(agent, IDVE) else FDVL
        own = [n for n in ("update", "_update") if getattr(type(agent), n, None) is not getattr(base, n, None)]
        if own:       # both graphs restate FDVL's and IDVE's steps in order: another order is not theirs to run
            raise ValueError(f"compiled update: {type(agent).__name__} has its own {own[0]} (another step order "
                             f"than {base.__name__}'s); it runs eagerly")
        self.agent, self.cfg = agent, agent.cfg
        device = agent.device
        # float64 0-d tensors: an fp32 tensor meets each as it meets the Python float (the same rounding); where the
        # other side is 0-d too (a summed loss) the graph takes ``.float()`` of it, or the loss would turn float64
        floats = {name: torch.tensor(float(getattr(agent.cfg, name)), dtype=torch.float64, device=device)
                  for name in TENSOR_FIELDS if getattr(agent.cfg, name, None) is not None}
        self.tensor_cfg = replace(agent.cfg, **floats)   # what the agent's methods read inside the graph
        self.slots = {name: AdamSlots(opt) for name, opt in agent.optimizers().items()}
        # the fused graph restates the agent's weight and advantage methods and the value networks' forward: only
        # where the agent and its networks have them as ours
        ours = IDVE if isinstance(agent, IDVE) else FDVL
        values = [m for name, m in agent.modules().items() if name != "actor"]
        self.fused = (fused and all(getattr(type(agent), name, None) is getattr(ours, name, None)
                                    for name in REPLACED_METHODS)
                      and all(type(v) is StackedValue and type(v.net) is StackedMLP
                              and all(type(m) in (StackedLinear, StackedLayerNorm, torch.nn.ModuleList)
                                      for m in v.net.modules() if m is not v.net) for v in values))
        self.batches = Batches()
        graph = self._fused_graph if self.fused else self._update_graph
        self._graph = torch.compile(graph, backend=backend, fullgraph=True, dynamic=False)

    # ------------------------------------------------------------------ the graph
    def _reward(self, adam: dict, batch: dict, mask=None, mask_value_term: bool = True, penalty=None, qt=None):
        """``FDVL.update_reward`` with the compiled Adam: Q^r, then V^r on the targets, then the Polyak step. Fused:
        the twin Q^r networks (and their targets) in one product each; ``qt``: the targets' Q^r at the batch,
        computed before (the Q^r step leaves the targets as they are)."""
        a, c = self.agent, self.tensor_cfg
        obs, act = batch["observations"], batch["actions"]
        value = value_of if self.fused else (lambda net, *xs: net(*xs))
        with torch.no_grad():
            v_next = value(a.v, batch["next_observations"])
        qs = joint_values(twins(a.q1, a.q2), obs, act) if self.fused else [q(obs, act) for q in twins(a.q1, a.q2)]
        q_loss = q_td_loss(qs[0], batch["rewards"], batch["terminals"], v_next, c.gamma)
        q_loss = q_loss + c.l1.float() * l1_penalty(a.q1)
        if a.q2 is not None:
            q_loss = (q_loss + q_td_loss(qs[1], batch["rewards"], batch["terminals"], v_next, c.gamma)
                      + c.l1.float() * l1_penalty(a.q2))
        self.slots["q_opt"].step(q_loss, adam["q_opt"])
        if qt is None:
            with torch.no_grad():
                qt = self._q_target_rows([(obs, act)])[0] if self.fused else a.q_target(obs, act)
        v_loss = dual_value_loss(qt, value(a.v, obs), c.lam, mask, mask_value_term, c.value_conjugate,
                                 penalty) + c.l1.float() * l1_penalty(a.v)
        self.slots["v_opt"].step(v_loss, adam["v_opt"])
        soft_update_t(a.q1_target, a.q1, c.tau)
        if a.q2 is not None:
            soft_update_t(a.q2_target, a.q2, c.tau)
        return [q_loss.detach(), v_loss.detach()]

    def _qc_loss(self, dr_e, qc_e, vc_e, dr_v, qc_v, vc_v, use_violation: bool) -> torch.Tensor:
        """``IDVE.update_cost``'s Q^c loss (Eq 14 with its anchor, violation and L1 terms) on these values."""
        a, c = self.agent, self.tensor_cfg
        qc_loss = c.gap_weight.float() * behavioural_gap_loss(
            dr_e, qc_e - vc_e, dr_v, qc_v - vc_v, c.alpha, c.sparsity, use_violation, c.expert_clip,
            c.violation_cost_clip, c.violation_alpha)
        if self.cfg.cost_anchor:
            qc_loss = qc_loss + c.cost_anchor.float() * qc_e.pow(2).mean(-1).sum()
        if self.cfg.violation_l2 and use_violation:
            qc_loss = qc_loss + c.violation_l2.float() * qc_v.pow(2).mean(-1).sum()
        return qc_loss + c.l1.float() * l1_penalty(a.qc)

    def _cost(self, adam: dict, expert: dict, batch: dict, obs_v, act_v, use_violation: bool):
        """``IDVE.update_cost`` on the violation sample drawn before the graph (the expert half where none)."""
        a, c = self.agent, self.tensor_cfg
        obs_e, act_e = expert["observations"], expert["actions"]
        with torch.no_grad():
            dr_e = a.q_target(obs_e, act_e) - a.v(obs_e)
            dr_v = a.q_target(obs_v, act_v) - a.v(obs_v)
            vc_e, vc_v = a.vc(obs_e), a.vc(obs_v)
        qc_e, qc_v = a.qc(obs_e, act_e), a.qc(obs_v, act_v)
        qc_loss = self._qc_loss(dr_e, qc_e, vc_e, dr_v, qc_v, vc_v, use_violation)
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

    # ------------------------------------------------------------------ the fused graph (``fused=True``)
    def _q_target_rows(self, parts: list[tuple]) -> list[torch.Tensor]:
        """``agent.q_target`` at each (obs, act) of ``parts``: both target networks and every part in one product."""
        a = self.agent
        outs = rows_of(twins(a.q1_target, a.q2_target), parts)
        return outs[0] if len(outs) == 1 else [torch.min(q1, q2) for q1, q2 in zip(*outs)]

    def _advantages(self, parts: list[tuple]) -> list[torch.Tensor]:
        """delta^r = Q^r_target - V^r (``agent.reward_advantage``) at each (obs, act) of ``parts``, no gradient."""
        with torch.no_grad():
            q = self._q_target_rows(parts)
            v = rows_of([self.agent.v], [(part[0],) for part in parts])[0]
            return [qi - vi for qi, vi in zip(q, v)]

    def _fused_graph(self, adam: dict, phase: str, batch: dict, expert: dict, obs_v, act_v, floor: float):
        """``_update_graph``'s maths with fewer products: the reward side's twins in one product; after it, delta^r
        once at the batch and the violation sample (the expert half is the batch's first half) for the cost side
        and the actor; V^c before its step once at every state the update reads it at."""
        a, c = self.agent, self.tensor_cfg
        obs, act = batch["observations"], batch["actions"]
        if phase in ("fdvl", "warmup"):
            losses = self._reward(adam, batch)
            adv = self._advantages([(obs, act)])[0]
            if phase == "warmup" and self.cfg.warmup_actor == "exp":        # IDVE.warmup_weight
                weight = torch.clamp(torch.exp(c.awr_temperature * adv), max=c.awr_clip)
            else:
                weight = a.weight_of(adv)
            return torch.stack([*losses, self._actor(adam, batch, weight)])
        use_violation = phase == "main_violation"
        obs_e, act_e = expert["observations"], expert["actions"]
        n = obs_e.shape[1]
        next_value = self.cfg.cost_advantage_form == "next_value"
        with torch.no_grad():                       # IDVE.reward_side_cost, and V^c at the cost side's states
            vc_at = rows_of([a.vc], [(obs,)] + ([(batch["next_observations"],)] if next_value else [])
                            + ([(obs_v,)] if use_violation else []))[0]
            vc_obs = vc_at[0]
            qt = None
            if next_value:
                dc = (1.0 - batch["terminals"]) * vc_at[1] - vc_obs
            elif same_shapes([a.q1_target, a.qc]):     # Q^c with the target Q^r networks the reward side reads
                *q_targets, qc_obs = joint_values([*twins(a.q1_target, a.q2_target), a.qc], obs, act)
                qt = q_targets[0] if len(q_targets) == 1 else torch.min(*q_targets)
                dc = qc_obs - vc_obs
            else:
                dc = value_of(a.qc, obs, act) - vc_obs
            vc_e = vc_obs[:, :n]
            vc_v = vc_at[-1] if use_violation else vc_e
        mask = (dc <= 0).float()
        mode = self.cfg.flagged_moves
        if mode == "absorbing":                     # the flagged moves' rewards and ends: obs and act stay
            losses = self._reward(adam, absorb_flagged_moves(batch, mask, floor), qt=qt)
        elif mode == "penalised":
            losses = self._reward(adam, batch, penalty=torch.clamp(dc, min=0.0), qt=qt)
        else:
            losses = self._reward(adam, batch, mask, mask_value_term=mode == "dropped", qt=qt)
        # IDVE.update_cost
        advs = self._advantages([(obs, act)] + ([(obs_v, act_v)] if use_violation else []))
        dr_batch = advs[0]
        dr_e = dr_batch[:, :n]
        dr_v = advs[-1] if use_violation else dr_e
        if use_violation:
            qc_e, qc_v = rows_of([a.qc], [(obs_e, act_e), (obs_v, act_v)])[0]
        else:
            qc_e = qc_v = value_of(a.qc, obs_e, act_e)         # the loss reads no violation term then
        qc_loss = self._qc_loss(dr_e, qc_e, vc_e, dr_v, qc_v, vc_v, use_violation)
        self.slots["qc_opt"].step(qc_loss, adam["qc_opt"])
        with torch.no_grad():
            q_cost = value_of(a.qc, obs, act)
        if c.cost_value == "hinge":
            v_next, vc_expert = rows_of([a.vc], [(batch["next_observations"],), (obs_e,)])[0]
            vc_loss = hinge_cost_value_loss(v_next, q_cost, batch["terminals"], vc_expert, c.gamma,
                                            c.vc_next_weight, c.vc_expert_anchor)
        else:
            vc_loss = cost_value_loss(value_of(a.vc, batch["next_observations"]), q_cost, c.gamma, c.vc_expectile)
        vc_loss = vc_loss + c.l1.float() * l1_penalty(a.vc)
        self.slots["vc_opt"].step(vc_loss, adam["vc_opt"])
        losses += [qc_loss.detach(), vc_loss.detach()]
        if mode == "penalised":                     # IDVE.masked_weight on the delta^r above
            weight = a.weight_of(dr_batch - torch.clamp(dc, min=0.0))
        else:
            weight = a.weight_of(dr_batch) * (dc <= 0).float()
        losses.append(self._actor(adam, batch, weight))
        return torch.stack([*losses, mask.mean()])

    # ------------------------------------------------------------------ one update
    def __call__(self, data) -> dict:
        a, cfg = self.agent, self.cfg
        # the eager update's draws; gathered by ``Batches`` in the fused update where the samplers are ours
        buffer = getattr(a, "buffer", None)
        ours = (self.fused and type(data).mixed is OfflineData.mixed and type(data).sample is OfflineData.sample
                and (buffer is None or type(buffer).sample is ViolationBuffer.sample))
        expert, batch = (self.batches.mixed(data, cfg.batch_size, a.batch_gens) if ours
                         else data.mixed(cfg.batch_size, a.batch_gens))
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
                obs_v, act_v = (self.batches.violation(a.buffer, expert["observations"].shape[1], a.batch_gens)
                                if ours else a.buffer.sample(expert["observations"].shape[1], a.batch_gens))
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


def compile_update(agent: FDVL, backend="inductor", fused: bool = True) -> FDVL:
    """The agent with its ``update`` replaced by the compiled whole update (``CompiledUpdate``); returns it.
    ``backend``: torch.compile's (``"eager"`` traces the same graph without generating code: the tests' quick
    check of the graph's maths); ``fused``: the graph with fewer, larger products (``False``: the agent's own
    sequence of network calls)."""
    agent.update = CompiledUpdate(agent, backend, fused)
    return agent
