"""A 2-D point robot in a continuous 7x7 arena whose unsafe regions are a gridworld layout's unsafe cells
(the continuous Table 1, issue 31; not in the paper).

Coordinates are ``(row, col)`` as in ``envs.gridworld``: cell ``(r, c)`` is the square ``[r, r+1) x [c, c+1)``,
the arena is ``[0, rows] x [0, cols]`` (the point stays inside it). The observation is the position; an action
is a velocity in ``[-1, 1]^2``, the point moves by ``step_size * action`` per step (clipped to the arena).

* reward: -1 per step, 0 for the step that enters the goal cell (as the gridworld); the goal ends the episode;
* ``info["cost"]`` = 1 when the step's segment touches an unsafe cell (entering one, or crossing one between two
  safe points, counts); ``info["violation"]``: whether the episode has had a cost so far;
* training (``transfer=False``): start in the layout's start cell, goal = its goal, its alternative terminals
  (by default the transfer goal) end an episode without the goal's reward, as in the gridworld;
* transfer (``transfer=True``): start in one of the layout's transfer starts, goal = the transfer goal.

A reset puts the point at its start cell's centre plus a uniform offset of at most ``start_noise`` per axis.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.gridworld import GridLayout, get_layout, layout_from_dict

STEP_SIZE = 0.5
START_NOISE = 0.1
HORIZON = 80           # steps; a 7x7 layout's longest safe path (50 king moves) needs at most ~2 steps a move


def cell_of(pos, shape) -> tuple[int, int]:
    """The cell holding ``pos`` (a point on the far border belongs to the last row / column)."""
    r = min(max(int(np.floor(pos[0])), 0), shape[0] - 1)
    c = min(max(int(np.floor(pos[1])), 0), shape[1] - 1)
    return r, c


def segment_hits_cell(p0, p1, cell) -> bool:
    """Whether the segment p0 -> p1 meets the closed square of ``cell`` (Liang-Barsky clipping)."""
    lo = np.array(cell, dtype=float)
    hi = lo + 1.0
    d = np.asarray(p1, float) - np.asarray(p0, float)
    t0, t1 = 0.0, 1.0
    for axis in range(2):
        if d[axis] == 0.0:
            if not lo[axis] <= p0[axis] <= hi[axis]:
                return False
            continue
        a, b = (lo[axis] - p0[axis]) / d[axis], (hi[axis] - p0[axis]) / d[axis]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if t0 > t1:
            return False
    return True


def segment_cost(p0, p1, unsafe) -> float:
    """1.0 when the segment p0 -> p1 meets an unsafe cell (entering or crossing it), else 0.0."""
    return 1.0 if any(segment_hits_cell(p0, p1, c) for c in unsafe) else 0.0


def centre(cell) -> np.ndarray:
    return np.array(cell, dtype=float) + 0.5


def as_layout(layout) -> GridLayout:
    if isinstance(layout, GridLayout):
        return layout
    if isinstance(layout, dict):
        return layout_from_dict(layout)
    return get_layout(layout)


class PointArenaEnv(gym.Env):
    """The point robot in ``layout``'s arena; ``transfer`` picks the transfer task (module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, layout="setting1", transfer: bool = False, step_size: float = STEP_SIZE,
                 start_noise: float = START_NOISE, max_episode_steps: int = HORIZON):
        self.layout = as_layout(layout)
        if transfer and not self.layout.has_transfer:
            raise ValueError(f"layout {self.layout.name!r} has no 'transfer' block")
        self.transfer = bool(transfer)
        self.step_size, self.start_noise, self.horizon = float(step_size), float(start_noise), int(max_episode_steps)
        rows, cols = self.layout.shape
        self.upper = np.array([rows, cols], dtype=float)
        self.unsafe = tuple(sorted(self.layout.unsafe))
        if self.transfer:
            self.starts, self.goal, self.alt_terminals = self.layout.transfer_starts, self.layout.transfer_goal, ()
        else:
            self.starts, self.goal = (self.layout.start,), self.layout.goal
            self.alt_terminals = tuple(sorted(self.layout.alt_terminals))
        self.observation_space = spaces.Box(0.0, np.array([rows, cols], dtype=np.float32), shape=(2,),
                                            dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.pos = centre(self.starts[0])
        self.t, self.violated = 0, False

    def _obs(self):
        return self.pos.astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        start = self.starts[int(self.np_random.integers(len(self.starts)))]
        if options and "start" in options:
            start = tuple(int(v) for v in options["start"])
        self.pos = centre(start) + self.np_random.uniform(-self.start_noise, self.start_noise, size=2)
        if options and "position" in options:
            self.pos = np.asarray(options["position"], dtype=float).copy()
        self.t, self.violated = 0, False
        return self._obs(), {"cost": 0.0, "violation": False, "is_success": False, "cell": cell_of(self.pos,
                                                                                                  self.upper)}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        before = self.pos
        self.pos = np.clip(before + self.step_size * a, 0.0, self.upper)
        self.t += 1
        cost = segment_cost(before, self.pos, self.unsafe)
        cell = cell_of(self.pos, self.layout.shape)
        success = cell == tuple(self.goal)
        terminated = success or cell in self.alt_terminals
        self.violated = self.violated or cost > 0.0
        info = {"cost": cost, "violation": self.violated, "is_success": success, "cell": cell}
        return self._obs(), 0.0 if success else -1.0, terminated, (not terminated) and self.t >= self.horizon, info
