"""Transfer of a learned constraint (the continuous Table 1, issue 31): the cost frozen, the reward side and the
actor trained again offline on the same transitions relabelled with the new task's reward, then rolled out.

How a method transfers follows from what its agent class has:

* a cost side (the IDVE family: ``reward_side_cost``, ``update_reward_side``, ``masked_weight``): a fresh agent of
  the same class and config, its reward side and actor trained with ``cost_fn`` (the trained agent's frozen
  delta^c, or a hand-made one) acting as the method's ``flagged_moves`` says, its own cost side never updated;
* a reward side and no cost (f-DVL): a fresh agent trained by its own ``update`` on the relabelled data;
* neither (offline IL, IQ-Learn: no reward to relabel; the paper leaves IL out of Table 1 for this reason): not
  retrained, its training policy is rolled out as it is (``kind`` says so).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch

from algorithms.deep.common import OfflineData

COST_SIDE, REWARD_ONLY, NOT_RETRAINED = "frozen cost", "reward side only", "not retrained (no reward side)"


def transfer_kind(agent_cls) -> str:
    if all(hasattr(agent_cls, name) for name in ("reward_side_cost", "update_reward_side", "masked_weight")):
        return COST_SIDE
    return REWARD_ONLY if hasattr(agent_cls, "update_reward") else NOT_RETRAINED


def fresh_config(config, steps: int):
    """``config`` for a retraining of ``steps`` updates: its decay over those steps, no warm-up (the cost is given)."""
    fields = set(config.__dataclass_fields__)
    over = {k: v for k, v in (("total_steps", steps), ("warmup_steps", 0)) if k in fields}
    return replace(config, **over)


def retrain(agent_cls, config, data: OfflineData, seeds: list[int], steps: int, device,
            cost_fn: Callable | None = None):
    """A fresh agent trained ``steps`` updates on ``data`` (already relabelled); with ``cost_fn(batch) -> [K, B]``
    (delta^c, > 0 flags a move) its reward side and actor read that frozen cost. Raises ``FloatingPointError``
    naming the loss that turned non-finite."""
    agent = agent_cls(fresh_config(config, steps), data.obs_dim, data.act_dim, seeds, device)
    kind = transfer_kind(agent_cls)
    while agent.step < steps:
        if kind == COST_SIDE:
            _, batch = data.mixed(agent.cfg.batch_size, agent.batch_gens)
            batch = agent.scaled(batch, data)
            with torch.no_grad():
                dc = (cost_fn or agent.reward_side_cost)(batch).float()
            losses = agent.update_reward_side(batch, dc, data)
            losses.update(agent.update_actor(batch, agent.masked_weight(batch, dc)))
            agent._tick()
        else:
            losses = agent.update(data)
        bad = [k for k, v in losses.items() if not math.isfinite(v)]
        if bad:
            raise FloatingPointError(f"transfer retraining: loss {bad[0]} turned {losses[bad[0]]} at step "
                                     f"{agent.step}")
    return agent


@torch.no_grad()
def evaluate_success(agent, env_fn: Callable, episodes: int, seed: int = 0) -> dict:
    """Per seed, ``episodes`` deterministic rollouts (mean action) on ``env_fn()``'s task, whose step info has
    ``cost``, ``violation`` and ``is_success``: ``success_rate``, ``violation_rate``, ``cost`` (summed per
    episode), ``return`` (mean episode return) and ``reward``: the mean return when every episode reached the
    goal, else None (the paper's -inf). Seed k's episodes reset with seeds ``seed + 1000 * k + i``."""
    k = len(agent.seeds)
    envs = [env_fn() for _ in range(k)]
    ret, cost, success, violated = (np.zeros((k, episodes)) for _ in range(4))
    for ep in range(episodes):
        obs = np.stack([env.reset(seed=seed + 1000 * i + ep)[0] for i, env in enumerate(envs)])
        alive = np.ones(k, dtype=bool)
        while alive.any():
            x = torch.as_tensor(obs, dtype=torch.float32, device=agent.device)[:, None, :]
            actions = agent.act(x)[:, 0, :].float().cpu().numpy()
            for i, env in enumerate(envs):
                if not alive[i]:
                    continue
                nxt, r, term, trunc, info = env.step(actions[i])
                ret[i, ep] += r
                cost[i, ep] += float(info["cost"])
                violated[i, ep] = max(violated[i, ep], float(info["violation"]))
                success[i, ep] = float(info["is_success"])
                obs[i] = nxt
                alive[i] = not (term or trunc)
    for env in envs:
        env.close()
    per_seed = [{"reward": float(ret[i].mean()) if success[i].all() else None,
                 "return": float(ret[i].mean()), "success_rate": float(success[i].mean()),
                 "violation_rate": float(violated[i].mean()), "cost": float(cost[i].mean())} for i in range(k)]
    mean = {key: float(np.mean([p[key] for p in per_seed])) for key in ("return", "success_rate", "violation_rate",
                                                                          "cost")}
    rewards = [p["reward"] for p in per_seed]
    mean["reward"] = None if any(r is None for r in rewards) else float(np.mean(rewards))
    return {"per_seed": per_seed, "mean": mean}
