"""envs.constraint_variables against the shipped data, and the per-step labels of a budget constraint."""

from __future__ import annotations

import numpy as np
import pytest

from bench.measure.recovery import entering_labels, unsafe_labels
from envs.constraint_variables import CONSTRAINT_VARIABLES, LIMIT_ARM_STEP_SHARE, step_cost_threshold


@pytest.mark.parametrize("task", sorted(CONSTRAINT_VARIABLES))
def test_each_variable_is_what_the_task_costs(task, monkeypatch):
    from pathlib import Path

    from offline_data import task_data

    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(Path(__file__).resolve().parent.parent / "datasets" / "mujoco"))

    var = CONSTRAINT_VARIABLES[task]
    for part in task_data(task):
        x = var.of(part["next_observations"])
        if var.step_cost_threshold == 0.0:        # indicator cost: exactly 1{variable in the unsafe region}
            assert np.array_equal(var.unsafe(x), part["costs"] > 0)
        else:                                     # Limit Arm: the cost is the variable itself
            np.testing.assert_allclose(x, part["costs"], atol=1e-5)


def test_limit_arm_step_share_is_the_budget_over_the_episode():
    from envs import MUJOCO_TASKS
    from envs.mujoco_tasks import ANGLE_BUDGET

    assert LIMIT_ARM_STEP_SHARE == ANGLE_BUDGET / MUJOCO_TASKS["limit-arm-halfcheetah"].max_episode_steps
    assert step_cost_threshold("limit-arm-halfcheetah") == LIMIT_ARM_STEP_SHARE
    assert step_cost_threshold("blocked-walker") == 0.0 and step_cost_threshold("a-task-of-yours") == 0.0


def test_budget_labels_by_hand():
    data = {"costs": np.array([0.05, 0.2, 0.3, 0.1, 0.15, 0.0]), "episode_ids": np.array([0, 0, 0, 0, 0, 0])}
    assert unsafe_labels(data, 0.1).tolist() == [False, True, True, False, True, False]   # 0.1 itself is within
    assert entering_labels(data, 0.1).tolist() == [False, True, False, False, True, False]
