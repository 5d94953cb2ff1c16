"""A one-dimensional constrained toy task for fast tests and examples (not from the paper).

A point on a line moves by ``0.1 * a`` per step (a in [-1, 1]). Like Blocked Half-Cheetah,
moving pays in either direction and moving left pays more (``left_bonus``), but entering
``x < wall_x`` costs 1 per step. Observation: ``[x, t / horizon]``; ``info`` carries ``cost``,
``violation`` (whether the episode has entered ``x < wall_x`` so far), ``x_position`` and ``x_velocity``.
Its offline data are made in-process by ``offline_data.point``.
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
        self.x, self.t, self.violated = 0.0, 0, False

    def _obs(self):
        return np.array([self.x, self.t / self.horizon], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.05, 0.05))
        self.t = 0
        self.violated = False
        return self._obs(), {"cost": 0.0, "violation": False, "x_position": self.x, "x_velocity": 0.0}

    def step(self, action):
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        dx = 0.1 * a
        self.x += dx
        self.t += 1
        reward = abs(dx) / 0.1 * (self.left_bonus if dx < 0 else 1.0) - 0.1 * a * a
        cost = 1.0 if self.x < self.wall_x else 0.0
        self.violated = self.violated or cost > 0.0
        info = {"cost": cost, "violation": self.violated, "x_position": self.x, "x_velocity": dx / 0.1}
        return self._obs(), float(reward), False, self.t >= self.horizon, info

