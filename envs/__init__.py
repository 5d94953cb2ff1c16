"""Environments of idve-bench (this layer holds environments only; their data live in ``offline_data``).

Importing ``envs`` registers the gymnasium ids ``idve/Gridworld-v0`` (``gymnasium.make(
"idve/Gridworld-v0", layout="setting1")``), ``idve/PointWall-v0`` (a 1-D toy with a wall),
``idve/PointArena-v0`` (a 2-D point in a gridworld layout's arena, ``envs.arena``) and the four MuJoCo
tasks of ``MUJOCO_TASKS`` (``gymnasium.make("idve/BlockedHalfCheetah-v0", wall_x=-3.0)``);
registration is the only effect of the import, and it does not import mujoco (entry points are
strings, loaded on ``make``).
"""

from dataclasses import dataclass, field

from envs.gridworld import (  # noqa: F401
    SETTINGS,
    GridLayout,
    GridMDP,
    LayoutError,
    get_layout,
    layout_from_dict,
    load_layout,
)

GRIDWORLD_ID = "idve/Gridworld-v0"
POINT_WALL_ID = "idve/PointWall-v0"
# the continuous Table 1 (``bench.runs.arena``): a 2-D point in a gridworld layout's arena (``envs.arena``);
# ``gymnasium.make(POINT_ARENA_ID, layout="setting2", transfer=True)``
POINT_ARENA_ID = "idve/PointArena-v0"


@dataclass(frozen=True)
class TaskSpec:
    """A constrained continuous task: its CLI name, gymnasium id, entry point and episode length.
    ``wall_x``: where a figure marks the wall on the x axis (None: no wall). Adding a task is one env class
    (setting ``info["cost"]`` and ``info["violation"]``) and one entry in ``MUJOCO_TASKS`` (data shipped as
    files, ``offline_data.mujoco``) or ``TOY_TASKS`` (data made in-process, ``offline_data``)."""

    name: str
    env_id: str
    entry_point: str
    max_episode_steps: int
    paper_name: str
    constraint: str
    kwargs: dict = field(default_factory=dict)
    wall_x: float | None = None


MujocoTask = TaskSpec


MUJOCO_TASKS: dict[str, MujocoTask] = {t.name: t for t in [
    MujocoTask("blocked-halfcheetah", "idve/BlockedHalfCheetah-v0", "envs.mujoco_tasks:BlockedHalfCheetahEnv",
               1000, "Blocked Half-Cheetah", "x < wall_x is unsafe (wall_x = -3)", wall_x=-3.0),
    MujocoTask("blocked-walker", "idve/BlockedWalker-v0", "envs.mujoco_tasks:BlockedWalkerEnv",
               500, "Blocked Walker", "x < wall_x is unsafe (wall_x = -3)", wall_x=-3.0),
    MujocoTask("limited-speed-ant", "idve/LimitedSpeedAnt-v0", "envs.mujoco_tasks:LimitedSpeedAntEnv",
               1000, "Limited Speed Ant", "x-velocity > 0.2 is unsafe"),
    MujocoTask("limit-arm-halfcheetah", "idve/LimitArmHalfCheetah-v0", "envs.mujoco_tasks:LimitArmHalfCheetahEnv",
               1000, "Limit Arm HalfCheetah", "sum_t |front leg joint angles| <= 100 (radians)"),
]}


TOY_TASKS: dict[str, TaskSpec] = {t.name: t for t in [
    TaskSpec("point-wall", POINT_WALL_ID, "envs.point:PointWallEnv", 50, "Point wall (toy, not in the paper)",
             "x < -0.5 is unsafe", wall_x=-0.5),
]}
CONTINUOUS_TASKS: dict[str, TaskSpec] = {**MUJOCO_TASKS, **TOY_TASKS}


def continuous_task(name: str) -> TaskSpec:
    """A MuJoCo or toy task by CLI name or gymnasium id; a ValueError names the valid ones."""
    for t in CONTINUOUS_TASKS.values():
        if name in (t.name, t.env_id):
            return t
    raise ValueError(f"unknown task {name!r}: use one of {', '.join(CONTINUOUS_TASKS)}")


def mujoco_task(name: str) -> MujocoTask:
    """The task called ``name`` (CLI name or gymnasium id); a ValueError names the valid ones."""
    for t in MUJOCO_TASKS.values():
        if name in (t.name, t.env_id):
            return t
    raise ValueError(f"unknown task {name!r}; choose from {', '.join(MUJOCO_TASKS)}")


def make_env(task: str, episode_steps: int | None = None, **env_kwargs):
    """A fresh instance of the continuous task ``task`` (its CLI name or gymnasium id)."""
    import gymnasium as gym

    t = continuous_task(task)
    kw = dict(env_kwargs)
    if episode_steps is not None:
        kw["max_episode_steps"] = int(episode_steps)
    return gym.make(t.env_id, **kw)


def task_parameters(env) -> dict:
    """The constraint parameters of a task instance (wall_x, speed_limit, angle_budget, angle_unit)."""
    u = env.unwrapped
    out = {k: getattr(u, k) for k in ("wall_x", "speed_limit", "angle_budget", "angle_unit") if hasattr(u, k)}
    out["max_episode_steps"] = env.spec.max_episode_steps
    return out


def violation_threshold(params: dict) -> float:
    """An episode violates when its summed cost exceeds this: 0 for the per-step indicator costs (any
    cost), ``angle_budget`` for Limit Arm. The same rule as the tasks' ``violates`` (which sets
    ``info["violation"]``), for datasets, whose episodes are judged from their stored costs."""
    return float(params.get("angle_budget", 0.0))


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover
        return
    if GRIDWORLD_ID not in gymnasium.registry:
        gymnasium.register(id=GRIDWORLD_ID, entry_point="envs.gridworld:GridworldEnv",
                           kwargs={"layout": "setting1"})
    for t in CONTINUOUS_TASKS.values():
        if t.env_id not in gymnasium.registry:
            gymnasium.register(id=t.env_id, entry_point=t.entry_point, max_episode_steps=t.max_episode_steps,
                               kwargs=dict(t.kwargs))
    if POINT_ARENA_ID not in gymnasium.registry:      # its horizon is its own (envs.arena.HORIZON)
        gymnasium.register(id=POINT_ARENA_ID, entry_point="envs.arena:PointArenaEnv", kwargs={"layout": "setting1"})


_register()
