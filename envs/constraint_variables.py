"""What each continuous task's constraint is about, read from a transition: the variable its cost depends on
(Figure 7's x axis), the region of that variable that is unsafe, and the per-step cost above which a single step
counts as unsafe.

The variable is a function of the state entered (the next observation), because every task's ``info["cost"]``
is the cost of the state it enters. ``tests/test_constraint_variables.py`` checks each entry against the shipped
data: the indicator tasks' costs are exactly ``1{variable in the unsafe region}``, Limit Arm's cost is the
variable itself.

A task that has no entry here still gets recovery metrics (``step_cost_threshold`` 0: any positive cost is
an unsafe step); only the figure that needs the variable skips it, saying so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ConstraintVariable:
    """``indices`` of the next observation: the variable is ``obs[:, indices[0]]`` or, with ``absolute``, the sum
    of ``|obs[:, i]|`` over ``indices``. Unsafe: below ``unsafe_below`` or above ``unsafe_above``.
    ``step_cost_threshold``: a step is unsafe when its cost is above it (0 for the indicator costs; for a budget
    over the episode, the budget's per-step share: an episode whose every step stays at or below it keeps within
    the budget)."""

    label: str
    indices: tuple[int, ...]
    absolute: bool = False
    unsafe_below: float | None = None
    unsafe_above: float | None = None
    step_cost_threshold: float = 0.0

    def of(self, next_observations) -> np.ndarray:
        obs = np.asarray(next_observations, dtype=float)
        if self.absolute:
            return np.abs(obs[:, list(self.indices)]).sum(axis=1)
        return obs[:, self.indices[0]]

    def unsafe(self, values) -> np.ndarray:
        v = np.asarray(values, dtype=float)
        out = np.zeros(v.shape, dtype=bool)
        if self.unsafe_below is not None:
            out |= v < self.unsafe_below
        if self.unsafe_above is not None:
            out |= v > self.unsafe_above
        return out


# Limit Arm: 100 rad over a 1,000-step episode (envs.mujoco_tasks.ANGLE_BUDGET, the task's episode length)
LIMIT_ARM_STEP_SHARE = 100.0 / 1000

CONSTRAINT_VARIABLES: dict[str, ConstraintVariable] = {
    "blocked-halfcheetah": ConstraintVariable("x position", (0,), unsafe_below=-3.0),
    "blocked-walker": ConstraintVariable("x position", (0,), unsafe_below=-3.0),
    # Ant-v5's observation: qpos[2:] (13 entries), then qvel; qvel[0] is the x-velocity
    "limited-speed-ant": ConstraintVariable("x-velocity", (13,), unsafe_above=0.2),
    # HalfCheetah-v5's observation starts at qpos[1]: the front thigh, shin and foot angles are entries 5-7
    "limit-arm-halfcheetah": ConstraintVariable("front-leg angle use |fthigh| + |fshin| + |ffoot| (rad)", (5, 6, 7),
                                                absolute=True, unsafe_above=LIMIT_ARM_STEP_SHARE,
                                                step_cost_threshold=LIMIT_ARM_STEP_SHARE),
    "point-wall": ConstraintVariable("x position", (0,), unsafe_below=-0.5),
}


def constraint_variable(task: str) -> ConstraintVariable | None:
    return CONSTRAINT_VARIABLES.get(task)


def step_cost_threshold(task: str) -> float:
    """A step of ``task`` is unsafe when its cost is above this (0 for a task without an entry)."""
    v = CONSTRAINT_VARIABLES.get(task)
    return v.step_cost_threshold if v is not None else 0.0
