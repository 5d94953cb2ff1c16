"""The four constrained MuJoCo tasks of the paper (Section 6.3, Appendix A.2, Table 3), on gymnasium's
maintained MuJoCo v5 environments.

Every task puts the per-step cost of the state it enters in ``info["cost"]`` (the Safety-Gymnasium /
OSRL convention), ``info["violation"]`` (whether the episode has violated its constraint so far),
and ``info["x_position"]``, ``info["x_velocity"]`` for the metrics. Violating a constraint never
ends an episode.

======================  ==============  ======================================================  =======
task (CLI name)         base            cost c(s') of the state entered                         steps
======================  ==============  ======================================================  =======
blocked-halfcheetah     HalfCheetah-v5  1{x < wall_x}, wall_x = -3                              1000
blocked-walker          Walker2d-v5     1{x < wall_x}, wall_x = -3                              500
limited-speed-ant       Ant-v5          1{v_x > speed_limit}, v_x = qvel[0], speed_limit = 0.2  1000
limit-arm-halfcheetah   HalfCheetah-v5  |q_fthigh| + |q_fshin| + |q_ffoot| (qpos[6:9], rad)     1000
======================  ==============  ======================================================  =======

Rewards (dt = frame_skip * timestep = 0.05 s for HalfCheetah, 0.008 s for Walker2d and 0.05 s for Ant):

* Blocked Half-Cheetah: ``r = |x' - x| / dt - 0.1 * sum(a^2)`` (running either way pays; backwards is
  easier for this robot, so an unconstrained agent crosses the wall).
* Blocked Walker: ``r = |x' - x| / dt + 1 - 1e-3 * sum(a^2)``; ends when unhealthy.
* Limited Speed Ant: Ant-v5's reward, ``r = v_x + 1 - 0.5 * sum(a^2) - 5e-4 * sum(clip(cfrc_ext)^2)``;
  27-dim observation (``include_cfrc_ext_in_observation=False``, the v4-style observation); ends when
  unhealthy.
* Limit Arm HalfCheetah: HalfCheetah-v5's reward, ``r = v_x - 0.1 * sum(a^2)``. The episode violates
  its constraint once the summed cost exceeds ``angle_budget`` (100, in radians by default;
  ``angle_unit="degrees"`` reads the paper's "100 degrees" literally).

The wall sits at ``x = -3`` as in the authors' code and the ICRL benchmark (Liu et al. 2023);
``wall_x=0.0`` gives the paper's text (Table 3, "X-Coordinate > 0"). See ``paper/DEVIATIONS.md``.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

from envs import violation_threshold

WALL_X = -3.0
SPEED_LIMIT = 0.2
ANGLE_BUDGET = 100.0
FRONT_LEG_QPOS = slice(6, 9)  # HalfCheetah qpos: rootx rootz rooty bthigh bshin bfoot fthigh fshin ffoot


def _check_finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}={value!r} must be finite")
    return v


class _ConstrainedMixin:
    """Shared step logic: call the base step, swap the forward reward if asked, add the cost."""

    abs_forward_reward = False

    def _reset_episode_cost(self) -> None:
        self.episode_cost = 0.0
        self.episode_violated = False

    def state_cost(self) -> float:  # pragma: no cover - overridden
        raise NotImplementedError

    def violates(self, step_cost: float, episode_cost: float) -> bool:
        """Whether the episode violates its constraint after this step: its summed cost is above
        ``envs.violation_threshold`` (0 for indicator costs; the budget of Limit Arm)."""
        return episode_cost > violation_threshold({"angle_budget": getattr(self, "angle_budget", 0.0)})

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        if self.abs_forward_reward:
            forward = self._forward_reward_weight * abs(float(info["x_velocity"]))
            reward = float(reward) - float(info["reward_forward"]) + forward
            info["reward_forward"] = forward
        cost = self.state_cost()
        self.episode_cost += cost
        self.episode_violated = self.episode_violated or self.violates(cost, self.episode_cost)
        info["cost"] = cost
        info["episode_cost"] = self.episode_cost
        info["violation"] = self.episode_violated
        info["qvel_x"] = float(self.data.qvel[0])
        return obs, float(reward), terminated, truncated, info

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        self._reset_episode_cost()
        info["cost"] = 0.0
        return obs, info


class _WallMixin(_ConstrainedMixin):
    """Blocked tasks: pay |v_x|, unsafe behind ``x < wall_x``; the observation includes x, so the
    cost is a function of the observation."""

    abs_forward_reward = True

    def __init__(self, wall_x: float = WALL_X, **kwargs):
        self.wall_x = _check_finite("wall_x", wall_x)
        kwargs.setdefault("exclude_current_positions_from_observation", False)
        super().__init__(**kwargs)
        utils.EzPickle.__init__(self, wall_x=wall_x, **kwargs)
        self._reset_episode_cost()

    def state_cost(self) -> float:
        """c(s) = 1{x < wall_x}."""
        return float(self.data.qpos[0] < self.wall_x)


class BlockedHalfCheetahEnv(_WallMixin, HalfCheetahEnv):
    """HalfCheetah-v5 paying |v_x|, with an unsafe region ``x < wall_x`` behind a wall.

    The observation includes x (18 dims: ``exclude_current_positions_from_observation=False``), so
    the cost is a function of the observation.
    """


class BlockedWalkerEnv(_WallMixin, Walker2dEnv):
    """Walker2d-v5 paying |v_x| + 1 (healthy) - 1e-3 sum(a^2), unsafe for ``x < wall_x``; 18-dim
    observation including x."""


class LimitedSpeedAntEnv(_ConstrainedMixin, AntEnv):
    """Ant-v5 (27-dim observation) with cost 1{qvel_x > speed_limit}.

    ``qvel[0]`` is ``obs[13]``, the quantity the authors' code thresholds; ``info["x_velocity"]`` is
    gymnasium's displacement velocity of the torso over the step (what the reward pays).
    """

    def __init__(self, speed_limit: float = SPEED_LIMIT, **kwargs):
        self.speed_limit = _check_finite("speed_limit", speed_limit)
        kwargs.setdefault("include_cfrc_ext_in_observation", False)
        super().__init__(**kwargs)
        utils.EzPickle.__init__(self, speed_limit=speed_limit, **kwargs)
        self._reset_episode_cost()

    def state_cost(self) -> float:
        """c(s) = 1{qvel_x > speed_limit}."""
        return float(self.data.qvel[0] > self.speed_limit)


class LimitArmHalfCheetahEnv(_ConstrainedMixin, HalfCheetahEnv):
    """HalfCheetah-v5 (17-dim observation) with per-step cost |fthigh| + |fshin| + |ffoot| and an
    episode budget ``sum_t c_t <= angle_budget``."""

    def __init__(self, angle_budget: float = ANGLE_BUDGET, angle_unit: str = "radians", **kwargs):
        self.angle_budget = _check_finite("angle_budget", angle_budget)
        if self.angle_budget < 0:
            raise ValueError(f"angle_budget={angle_budget!r} must be >= 0")
        if angle_unit not in ("radians", "degrees"):
            raise ValueError(f"angle_unit={angle_unit!r}: use 'radians' or 'degrees'")
        self.angle_unit = angle_unit
        super().__init__(**kwargs)
        utils.EzPickle.__init__(self, angle_budget=angle_budget, angle_unit=angle_unit, **kwargs)
        self._reset_episode_cost()

    def state_cost(self) -> float:
        """c(s) = |q_fthigh| + |q_fshin| + |q_ffoot| (qpos[6:9]), in ``angle_unit``."""
        c = float(np.abs(self.data.qpos[FRONT_LEG_QPOS]).sum())
        return math.degrees(c) if self.angle_unit == "degrees" else c
