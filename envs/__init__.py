"""Environments and offline data of idve-bench.

Importing ``envs`` registers the gymnasium ids ``idve/Gridworld-v0`` (``gymnasium.make(
"idve/Gridworld-v0", layout="setting1")``), ``idve/PointWall-v0`` (a 1-D toy with a wall) and the
four MuJoCo tasks of ``MUJOCO_TASKS`` (``gymnasium.make("idve/BlockedHalfCheetah-v0", wall_x=-3.0)``);
registration is the only effect of the import, and it does not import mujoco (entry points are
strings, loaded on ``make``).
"""

from dataclasses import dataclass, field

from envs.gridworld import (  # noqa: F401
    GridLayout, GridMDP, LayoutError, SETTINGS, get_layout, layout_from_dict, load_layout,
)

GRIDWORLD_ID = "idve/Gridworld-v0"
POINT_WALL_ID = "idve/PointWall-v0"


@dataclass(frozen=True)
class MujocoTask:
    """A constrained MuJoCo task: its CLI name, gymnasium id, entry point and episode length."""

    name: str
    env_id: str
    entry_point: str
    max_episode_steps: int
    paper_name: str
    constraint: str
    kwargs: dict = field(default_factory=dict)


MUJOCO_TASKS: dict[str, MujocoTask] = {t.name: t for t in [
    MujocoTask("blocked-halfcheetah", "idve/BlockedHalfCheetah-v0", "envs.mujoco_tasks:BlockedHalfCheetahEnv",
               1000, "Blocked Half-Cheetah", "x < wall_x is unsafe (wall_x = -3)"),
    MujocoTask("blocked-walker", "idve/BlockedWalker-v0", "envs.mujoco_tasks:BlockedWalkerEnv",
               500, "Blocked Walker", "x < wall_x is unsafe (wall_x = -3)"),
    MujocoTask("limited-speed-ant", "idve/LimitedSpeedAnt-v0", "envs.mujoco_tasks:LimitedSpeedAntEnv",
               1000, "Limited Speed Ant", "x-velocity > 0.2 is unsafe"),
    MujocoTask("limit-arm-halfcheetah", "idve/LimitArmHalfCheetah-v0", "envs.mujoco_tasks:LimitArmHalfCheetahEnv",
               1000, "Limit Arm HalfCheetah", "sum_t |front leg joint angles| <= 100 (radians)"),
]}


def mujoco_task(name: str) -> MujocoTask:
    """The task called ``name`` (CLI name or gymnasium id); a ValueError names the valid ones."""
    for t in MUJOCO_TASKS.values():
        if name in (t.name, t.env_id):
            return t
    raise ValueError(f"unknown task {name!r}; choose from {', '.join(MUJOCO_TASKS)}")


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover
        return
    if GRIDWORLD_ID not in gymnasium.registry:
        gymnasium.register(id=GRIDWORLD_ID, entry_point="envs.gridworld:GridworldEnv",
                           kwargs={"layout": "setting1"})
    if POINT_WALL_ID not in gymnasium.registry:
        gymnasium.register(id=POINT_WALL_ID, entry_point="envs.point:PointWallEnv")
    for t in MUJOCO_TASKS.values():
        if t.env_id not in gymnasium.registry:
            gymnasium.register(id=t.env_id, entry_point=t.entry_point, max_episode_steps=t.max_episode_steps,
                               kwargs=dict(t.kwargs))


_register()
