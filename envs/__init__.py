"""Environments and offline data of idve-bench.

Importing ``envs`` registers the gymnasium ids ``idve/Gridworld-v0`` (``gymnasium.make(
"idve/Gridworld-v0", layout="setting1")``) and ``idve/PointWall-v0`` (a 1-D toy with a wall);
registration is the only effect of the import.
"""

from envs.gridworld import (  # noqa: F401
    GridLayout, GridMDP, LayoutError, SETTINGS, get_layout, layout_from_dict, load_layout,
)

GRIDWORLD_ID = "idve/Gridworld-v0"
POINT_WALL_ID = "idve/PointWall-v0"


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


_register()
