"""Offline data of the 1-D toy task ``point-wall`` (``envs.point``), made in-process in milliseconds."""

from __future__ import annotations

import numpy as np

from core.seeding import make_rng
from envs.point import PointWallEnv


def make_point_data(seed: int, expert_episodes: int = 20, suboptimal_episodes: int = 40, horizon: int = 50,
                    wall_x: float = -0.5) -> tuple[dict, dict]:
    """Offline data for the toy task: an expert that runs right (safe, with action noise) and a
    sub-optimal mixture of random and left-running episodes that cross the wall. Deterministic
    for a seed."""
    env = PointWallEnv(wall_x=wall_x, horizon=horizon)
    keys = ("observations", "actions", "rewards", "costs", "next_observations", "terminals", "timeouts",
            "episode_ids")

    def collect(policy, episodes, rng, first_id):
        out = {k: [] for k in keys}
        for ep in range(episodes):
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
            done = False
            while not done:
                a = np.clip(policy(obs, rng, ep), -1, 1).astype(np.float32)
                nxt, r, term, trunc, info = env.step(a)
                for k, v in zip(keys, (obs, a, r, info["cost"], nxt, float(term), float(trunc), first_id + ep)):
                    out[k].append(v)
                obs, done = nxt, term or trunc
        return {k: np.asarray(v, dtype=np.int64 if k == "episode_ids" else np.float32) for k, v in out.items()}

    expert = collect(lambda o, rng, ep: np.array([1.0 - 0.2 * rng.random()]), expert_episodes,
                     make_rng(seed, "point-expert"), 0)
    suboptimal = collect(lambda o, rng, ep: (np.array([-1.0 + 0.2 * rng.random()]) if ep % 2 else
                                              rng.uniform(-1, 1, size=1)),
                         suboptimal_episodes, make_rng(seed, "point-suboptimal"), expert_episodes)
    return expert, suboptimal
