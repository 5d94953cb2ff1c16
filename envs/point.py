"""A one-dimensional constrained toy task for fast tests and examples (not from the paper).

A point on a line moves by ``0.1 * a`` per step (a in [-1, 1]). Like Blocked Half-Cheetah,
moving pays in either direction and moving left pays more (``left_bonus``), but entering
``x < wall_x`` costs 1 per step. Observation: ``[x, t / horizon]``; ``info`` carries ``cost``,
``x_position`` and ``x_velocity``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PointWallEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, wall_x: float = -0.5, horizon: int = 50, left_bonus: float = 1.5):
        self.wall_x, self.horizon, self.left_bonus = float(wall_x), int(horizon), float(left_bonus)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.x, self.t = 0.0, 0

    def _obs(self):
        return np.array([self.x, self.t / self.horizon], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.05, 0.05))
        self.t = 0
        return self._obs(), {"cost": 0.0, "x_position": self.x, "x_velocity": 0.0}

    def step(self, action):
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        dx = 0.1 * a
        self.x += dx
        self.t += 1
        reward = abs(dx) / 0.1 * (self.left_bonus if dx < 0 else 1.0) - 0.1 * a * a
        cost = 1.0 if self.x < self.wall_x else 0.0
        info = {"cost": cost, "x_position": self.x, "x_velocity": dx / 0.1}
        return self._obs(), float(reward), False, self.t >= self.horizon, info


def make_point_data(seed: int, expert_episodes: int = 20, suboptimal_episodes: int = 40, horizon: int = 50,
                    wall_x: float = -0.5) -> tuple[dict, dict]:
    """Offline data for the toy task: an expert that runs right (safe, with action noise) and a
    sub-optimal mixture of random and left-running episodes that cross the wall. Deterministic
    for a seed."""
    from envs.seeding import make_rng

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
