"""Evaluation of seed-stacked policies on any gymnasium task that reports a cost in ``info``.

Per seed, ``episodes`` deterministic episodes (mean action); per episode the cumulative reward,
the cumulative cost, the feasible cumulative reward (reward until the first violation, the ICRL
benchmark's reward_nc) and whether the constraint was violated. Every task sets ``info["cost"]`` and
``info["violation"]`` (whether the episode has violated its constraint so far: the task's own rule, e.g.
a budget on the summed cost for Limit Arm); this evaluator reads them and defines nothing itself.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch


def step_violates(info: dict) -> bool:
    """``info["violation"]``; a task that does not set it is refused (one line)."""
    try:
        return bool(info["violation"])
    except KeyError:
        raise ValueError("the task's step info has no 'violation' key: every task must set info['cost'] and "
                         "info['violation']") from None


@torch.no_grad()
def evaluate(
    agent, env_fn: Callable[[], object], episodes: int = 10, seed: int = 0, max_steps: int | None = None
) -> dict:
    """Returns ``{"per_seed": [{reward, cost, feasible_reward, violation_rate}, ...], "mean": {...}}``.

    Seed k's episodes reset with seeds ``seed + 1000 * k + i``; all K policies step in lockstep.
    """
    k = len(agent.seeds)
    envs = [env_fn() for _ in range(k)]
    totals = {key: np.zeros((k, episodes)) for key in ("reward", "cost", "feasible_reward", "violated")}
    for ep in range(episodes):
        obs = np.stack([env.reset(seed=seed + 1000 * i + ep)[0] for i, env in enumerate(envs)])
        alive = np.ones(k, dtype=bool)
        feasible = np.ones(k, dtype=bool)
        t = 0
        while alive.any() and (max_steps is None or t < max_steps):
            x = torch.as_tensor(obs, dtype=torch.float32, device=agent.device)[:, None, :]
            actions = agent.act(x)[:, 0, :].float().cpu().numpy()
            for i, env in enumerate(envs):
                if not alive[i]:
                    continue
                nxt, r, term, trunc, info = env.step(actions[i])
                totals["reward"][i, ep] += r
                totals["cost"][i, ep] += float(info["cost"])
                if step_violates(info):
                    feasible[i] = False
                    totals["violated"][i, ep] = 1.0
                if feasible[i]:
                    totals["feasible_reward"][i, ep] += r
                obs[i] = nxt
                alive[i] = not (term or trunc)
            t += 1
    for env in envs:
        env.close()
    per_seed = [{"reward": float(totals["reward"][i].mean()), "cost": float(totals["cost"][i].mean()),
                 "feasible_reward": float(totals["feasible_reward"][i].mean()),
                 "violation_rate": float(totals["violated"][i].mean())} for i in range(k)]
    mean = {key: float(np.mean([p[key] for p in per_seed])) for key in per_seed[0]}
    return {"per_seed": per_seed, "mean": mean}
