"""The datasets layer: file format, store, checks, loading and sub-sampling (imports ``core`` and ``envs``).

``offline_data.gridworld`` builds a layout's expert and random-walk data in-process (deterministic for a
seed); ``offline_data.mujoco`` reads the shipped MuJoCo files (never generating: ``python -m bench.data
make`` does that); ``offline_data.point`` makes the toy task's data in-process. ``task_data`` and
``data_identity`` serve every continuous task the same way.
"""

from __future__ import annotations

from functools import lru_cache

POINT_DATA_VERSION = 1  # bumped by hand when offline_data/point.py or envs/point.py change the toy's data


@lru_cache(maxsize=8)
def task_data(task: str) -> tuple[dict, dict]:
    """(expert arrays, sub-optimal arrays) of a continuous task; a missing or damaged MuJoCo file is a
    one-line ``DataError`` naming the command that makes it."""
    from envs import TOY_TASKS, continuous_task

    name = continuous_task(task).name
    if name in TOY_TASKS:
        from offline_data.point import make_point_data

        return make_point_data(0)
    from offline_data.mujoco import load_dataset

    return load_dataset(name, "expert").arrays, load_dataset(name, "suboptimal").arrays


def data_identity(task: str) -> dict:
    """What identifies a task's data in run keys: the content checksums of the MuJoCo files (None while
    a file is missing), or the toy generator's version."""
    from envs import TOY_TASKS, continuous_task

    name = continuous_task(task).name
    if name in TOY_TASKS:
        return {"generator": "offline_data.point", "version": POINT_DATA_VERSION}
    from offline_data.mujoco import KINDS, stored_checksum

    return {kind: stored_checksum(name, kind) for kind in KINDS}
