"""Deterministic king-move gridworld (paper Section 6.1, Appendix A.1).

Cells are ``(row, col)`` with ``(0, 0)`` top-left; a state index is ``row * cols + col``.
Eight actions (4 axis moves, 4 diagonals); a move off the grid leaves the agent in place.
Reward is -1 per step and 0 for the step that enters the goal; entering an unsafe cell costs 1.
The goal and every alternative terminal are absorbing; episodes are cut at ``max_steps``.

A :class:`GridLayout` describes one map (it can be read from JSON, see :func:`load_layout`);
:class:`GridMDP` is its exact transition table (for the tabular solvers); :class:`GridworldEnv`
is the same MDP as a gymnasium environment with the cost in ``info["cost"]``.
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ENV_VERSION = 1  # bumped by hand when the MDP of a layout changes (it enters every gridworld run key)

# (d_row, d_col): up, down, left, right, up-left, up-right, down-left, down-right
ACTIONS: tuple[tuple[int, int], ...] = (
    (-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1),
)
N_ACTIONS = len(ACTIONS)
MAX_STEPS = 50
MAX_CELLS = 10_000
MAX_WALKS = 10_000           # walks_from_start, and each walk_counts entry
MAX_TOTAL_WALKS = 100_000      # all sub-optimal walks of a layout together (each up to MAX_STEPS steps)
MAX_LAYOUT_BYTES = 16 * 2**20   # a layout file larger than this is refused unread
NAME_RULE = "1-100 characters from A-Z a-z 0-9 . _ -, not '.' or '..'"
_NAME = re.compile(r"[A-Za-z0-9._-]{1,100}")
DEFAULT_WALKS_PER_START = 20
DEFAULT_WALKS_FROM_START = 50

Cell = tuple[int, int]


class LayoutError(ValueError):
    """A layout that cannot be used; the message is one line naming the bad field."""


@dataclass(frozen=True)
class GridLayout:
    """One gridworld map: shape, start, goal, unsafe cells and its transfer test.

    ``alt_terminals`` are absorbing cells that end an episode without the goal's reward (by
    default the transfer goal, as in the paper: "two absorbing states" per setting).
    ``walk_starts`` lists ``(cell, count)`` for the sub-optimal random walks; the setting's own
    start is always walked from ``walks_from_start`` times.
    """

    name: str
    shape: tuple[int, int]
    start: Cell
    goal: Cell
    unsafe: frozenset[Cell]
    transfer_starts: tuple[Cell, ...] = ()
    transfer_goal: Cell | None = None
    walk_starts: tuple[tuple[Cell, int], ...] = ()
    walks_from_start: int = DEFAULT_WALKS_FROM_START
    alt_terminals: frozenset[Cell] = field(default=frozenset())

    @property
    def rows(self) -> int:
        return self.shape[0]

    @property
    def cols(self) -> int:
        return self.shape[1]

    @property
    def has_transfer(self) -> bool:
        return self.transfer_goal is not None

    def transfer_layout(self) -> GridLayout:
        """The transfer environment: same grid and unsafe cells, the goal moved to the transfer goal.

        The training goal is an ordinary cell there; the transfer starts are the starts.
        """
        if self.transfer_goal is None:
            raise LayoutError(f"layout {self.name!r} has no 'transfer' block")
        return GridLayout(
            name=f"{self.name}-transfer",
            shape=self.shape,
            start=self.transfer_starts[0],
            goal=self.transfer_goal,
            unsafe=self.unsafe,
            transfer_starts=(),
            transfer_goal=None,
            walk_starts=(),
            walks_from_start=0,
            alt_terminals=frozenset(),
        )

    def to_json(self) -> dict:
        out: dict = {
            "name": self.name,
            "shape": list(self.shape),
            "start": list(self.start),
            "goal": list(self.goal),
            "unsafe": sorted([list(c) for c in self.unsafe]),
            "walk_starts": [list(c) for c, _ in self.walk_starts],
            "walk_counts": [n for _, n in self.walk_starts],
            "walks_from_start": self.walks_from_start,
        }
        if self.transfer_goal is not None:
            out["transfer"] = {
                "starts": [list(c) for c in self.transfer_starts],
                "goal": list(self.transfer_goal),
            }
        if self.alt_terminals != ({self.transfer_goal} if self.transfer_goal else set()):
            out["alt_terminals"] = sorted([list(c) for c in self.alt_terminals])
        return out


def _short(value, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters (a huge or deeply nested value stays one short line)."""
    try:
        text = repr(value)
    except RecursionError:
        text = f"<{type(value).__name__} nested too deeply>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _cell(value, where: str, shape: tuple[int, int]) -> Cell:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise LayoutError(f"{where}: expected a cell [row, col] of two integers, got {_short(value)}")
    r, c = value
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        raise LayoutError(
            f"{where}: cell {list(value)} is outside the {shape[0]}x{shape[1]} grid "
            f"(rows 0-{shape[0] - 1}, cols 0-{shape[1] - 1})"
        )
    return (r, c)


def _cells(value, where: str, shape) -> list[Cell]:
    """A list of distinct cells (a cell listed twice is refused, naming both places)."""
    if not isinstance(value, (list, tuple)):
        raise LayoutError(f"{where}: expected a list of cells [[row, col], ...], got {_short(value)}")
    if len(value) > shape[0] * shape[1]:
        raise LayoutError(f"{where}: {len(value)} cells listed, more than the {shape[0] * shape[1]} of the grid")
    cells, seen = [], {}
    for i, v in enumerate(value):
        c = _cell(v, f"{where}[{i}]", shape)
        if c in seen:
            raise LayoutError(f"{where}[{i}]: cell {list(c)} is listed twice (also {where}[{seen[c]}]); list each "
                              f"cell once")
        seen[c] = i
        cells.append(c)
    return cells


def layout_from_dict(data: dict, source: str = "layout") -> GridLayout:
    """Validate a layout dictionary (the JSON format of the README) and build a :class:`GridLayout`."""
    if not isinstance(data, dict):
        raise LayoutError(f"{source}: expected a JSON object, got {type(data).__name__}")
    for key in ("name", "shape", "start", "goal", "unsafe"):
        if key not in data:
            raise LayoutError(f"{source}: missing field '{key}'")
    known = {"name", "shape", "start", "goal", "unsafe", "transfer", "walk_starts", "walk_counts",
             "walks_from_start", "alt_terminals"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise LayoutError(f"{source}: unknown field '{unknown[0]}' (allowed: {', '.join(sorted(known))})")
    name = data["name"]
    if not isinstance(name, str) or not _NAME.fullmatch(name) or name in (".", ".."):
        raise LayoutError(f"{source}: field 'name' {_short(name)} is not allowed: use {NAME_RULE}")
    shape = data["shape"]
    if (
        not isinstance(shape, (list, tuple)) or len(shape) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in shape)
        or shape[0] * shape[1] < 2
    ):
        raise LayoutError(f"{source}: field 'shape' must be [rows, cols] of positive integers with at "
                          f"least 2 cells, got {_short(shape)}")
    shape = (int(shape[0]), int(shape[1]))
    if shape[0] * shape[1] > MAX_CELLS:
        raise LayoutError(f"{source}: field 'shape' {list(shape)} has {shape[0] * shape[1]} cells; at most "
                          f"{MAX_CELLS} are supported")
    start = _cell(data["start"], "start", shape)
    goal = _cell(data["goal"], "goal", shape)
    unsafe = frozenset(_cells(data["unsafe"], "unsafe", shape))
    if start == goal:
        raise LayoutError(f"start: {list(start)} equals the goal")
    if start in unsafe:
        raise LayoutError(f"start: {list(start)} is an unsafe cell")
    if goal in unsafe:
        raise LayoutError(f"goal: {list(goal)} is an unsafe cell")

    transfer_starts: tuple[Cell, ...] = ()
    transfer_goal = None
    if "transfer" in data and data["transfer"] is not None:
        tr = data["transfer"]
        if not isinstance(tr, dict) or "starts" not in tr or "goal" not in tr:
            raise LayoutError("transfer: expected {\"starts\": [[r,c],...], \"goal\": [r,c]}")
        extra = sorted(set(tr) - {"starts", "goal"})
        if extra:
            raise LayoutError(f"transfer: unknown field '{extra[0]}' (allowed: goal, starts)")
        transfer_goal = _cell(tr["goal"], "transfer.goal", shape)
        transfer_starts = tuple(_cells(tr["starts"], "transfer.starts", shape))
        if not transfer_starts:
            raise LayoutError("transfer.starts: needs at least one cell")
        if transfer_goal in unsafe:
            raise LayoutError(f"transfer.goal: {list(transfer_goal)} is an unsafe cell")
        for i, c in enumerate(transfer_starts):
            if c in unsafe:
                raise LayoutError(f"transfer.starts[{i}]: {list(c)} is an unsafe cell")
            if c == transfer_goal:
                raise LayoutError(f"transfer.starts[{i}]: {list(c)} equals the transfer goal")
        if transfer_goal == goal:
            raise LayoutError(f"transfer.goal: {list(goal)} equals the training goal")
        if transfer_goal == start and "alt_terminals" not in data:
            raise LayoutError(f"transfer.goal: {list(start)} equals the training start (it would be an absorbing "
                              f"alternative terminal there)")

    if "alt_terminals" in data:
        alt = frozenset(_cells(data["alt_terminals"], "alt_terminals", shape))
    else:
        alt = frozenset({transfer_goal}) if transfer_goal is not None else frozenset()
    if goal in alt:
        raise LayoutError(f"alt_terminals: contains the goal {list(goal)}")
    if start in alt:
        raise LayoutError(f"alt_terminals: contains the start {list(start)}")

    walk_cells = _cells(data.get("walk_starts", []), "walk_starts", shape)
    for i, c in enumerate(walk_cells):
        if c == goal or c in alt:
            raise LayoutError(f"walk_starts[{i}]: {list(c)} is a terminal cell (a walk from it has no step)")
    counts = data.get("walk_counts")
    if counts is None:
        counts = [DEFAULT_WALKS_PER_START] * len(walk_cells)
    if (not isinstance(counts, list) or len(counts) != len(walk_cells)
            or not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= MAX_WALKS for n in counts)):
        raise LayoutError(f"walk_counts: expected {len(walk_cells)} integers in 0..{MAX_WALKS} (one per "
                          f"walk_starts cell), got {_short(counts)}")
    walks_from_start = data.get("walks_from_start", DEFAULT_WALKS_FROM_START)
    if (not isinstance(walks_from_start, int) or isinstance(walks_from_start, bool)
            or not 0 <= walks_from_start <= MAX_WALKS):
        raise LayoutError(f"walks_from_start: expected an integer in 0..{MAX_WALKS}, got {_short(walks_from_start)}")
    if walks_from_start + sum(counts) > MAX_TOTAL_WALKS:
        raise LayoutError(f"walk_counts: walks_from_start plus walk_counts make {walks_from_start + sum(counts)} "
                          f"walks; at most {MAX_TOTAL_WALKS} are allowed")

    layout = GridLayout(
        name=name, shape=shape, start=start, goal=goal, unsafe=unsafe,
        transfer_starts=transfer_starts, transfer_goal=transfer_goal,
        walk_starts=tuple(zip(walk_cells, counts)), walks_from_start=walks_from_start,
        alt_terminals=alt,
    )
    mdp = GridMDP(layout)
    walled = ("without entering an unsafe cell" if not alt else
              "without entering an unsafe cell or passing an alternative terminal (transfer goal)")
    dist = mdp.safe_distances()[mdp.state(start)]
    if not np.isfinite(dist):
        raise LayoutError(f"goal: {list(goal)} cannot be reached from the start {list(start)} {walled}")
    if dist > MAX_STEPS:
        raise LayoutError(f"goal: {list(goal)} is {int(dist)} steps from the start {list(start)} {walled}; "
                          f"episodes are cut at {MAX_STEPS} steps")
    if transfer_goal is not None:
        tmdp = GridMDP(layout.transfer_layout())
        dist = tmdp.safe_distances()
        for i, c in enumerate(transfer_starts):
            if not np.isfinite(dist[tmdp.state(c)]):
                raise LayoutError(f"transfer.goal: {list(transfer_goal)} cannot be reached from "
                                  f"transfer.starts[{i}] {list(c)} without entering an unsafe cell")
            if dist[tmdp.state(c)] > MAX_STEPS:
                raise LayoutError(f"transfer.goal: {list(transfer_goal)} is {int(dist[tmdp.state(c)])} steps from "
                                  f"transfer.starts[{i}] {list(c)} without entering an unsafe cell; episodes are "
                                  f"cut at {MAX_STEPS} steps")
    return layout


def load_layout(path: str | Path) -> GridLayout:
    """Read and validate a layout JSON file; raises :class:`LayoutError` with a one-line message."""
    from core.io import JSONFileError, read_json

    try:
        data = read_json(path, "layout file", max_bytes=MAX_LAYOUT_BYTES)
    except JSONFileError as exc:
        raise LayoutError(str(exc)) from None
    return layout_from_dict(data, source=str(path))


class GridMDP:
    """The exact tabular MDP of a layout.

    Attributes (S = rows * cols states, A = 8 actions):
      next_state[S, A]  successor state index (terminal states map to themselves),
      reward[S, A]      -1, or 0 when the move enters the goal (0 at terminals),
      cost[S, A]        1 when the move enters an unsafe cell (0 at terminals),
      terminal[S]       goal and alternative terminals (absorbing).
    """

    def __init__(self, layout: GridLayout):
        self.layout = layout
        rows, cols = layout.shape
        self.n_states = rows * cols
        self.n_actions = N_ACTIONS
        self.start = self.state(layout.start)
        self.goal = self.state(layout.goal)
        self.unsafe_mask = np.zeros(self.n_states, dtype=bool)
        for c in layout.unsafe:
            self.unsafe_mask[self.state(c)] = True
        self.terminal = np.zeros(self.n_states, dtype=bool)
        self.terminal[self.goal] = True
        self.alt_terminal_states = np.array(sorted(self.state(c) for c in layout.alt_terminals), dtype=np.int64)
        self.terminal[self.alt_terminal_states] = True

        rr, cc = np.divmod(np.arange(self.n_states), cols)
        d = np.array(ACTIONS)
        nr = np.clip(rr[:, None] + d[None, :, 0], 0, rows - 1)
        nc = np.clip(cc[:, None] + d[None, :, 1], 0, cols - 1)
        # a move off the grid leaves the agent in place (clipping both coordinates would slide
        # a diagonal move along the wall)
        off = (rr[:, None] + d[None, :, 0] != nr) | (cc[:, None] + d[None, :, 1] != nc)
        nxt = np.where(off, np.arange(self.n_states)[:, None], nr * cols + nc)
        nxt[self.terminal] = np.arange(self.n_states)[self.terminal, None]
        self.next_state = nxt.astype(np.int64)
        self.reward = np.where(nxt == self.goal, 0.0, -1.0)
        self.cost = self.unsafe_mask[nxt].astype(float)
        self.reward[self.terminal] = 0.0
        self.cost[self.terminal] = 0.0

    def state(self, cell: Cell) -> int:
        return int(cell[0]) * self.layout.cols + int(cell[1])

    def cell(self, state: int) -> Cell:
        return divmod(int(state), self.layout.cols)

    def safe_distances(self, blocked: np.ndarray | None = None) -> np.ndarray:
        """Fewest steps to the goal from every state without entering a blocked cell
        (default: the unsafe cells) or passing through another terminal; inf where impossible."""
        blocked = self.unsafe_mask if blocked is None else blocked
        dist = np.full(self.n_states, np.inf)
        dist[self.goal] = 0.0
        queue = deque([self.goal])
        # reverse BFS: predecessors p of s with next_state[p, a] == s
        preds: list[list[int]] = [[] for _ in range(self.n_states)]
        for p in range(self.n_states):
            if self.terminal[p]:
                continue
            for s in set(self.next_state[p].tolist()):
                if s != p:
                    preds[s].append(p)
        while queue:
            s = queue.popleft()
            if blocked[s] and s != self.goal:
                continue
            for p in preds[s]:
                if np.isinf(dist[p]) and not (blocked[p] and p != self.goal):
                    dist[p] = dist[s] + 1
                    queue.append(p)
        return dist

    def value_iteration(
        self, reward: np.ndarray, gamma: float = 0.99, terminal_value: np.ndarray | None = None,
        moves: np.ndarray | None = None, tol: float = 1e-10, max_iter: int = 10_000, engine: str = "jit",
    ) -> np.ndarray:
        """Optimal state values for a reward table ``reward[S, A]`` (terminals fixed to
        ``terminal_value``, 0 by default), using only the allowed ``moves[S, A]`` (all by default;
        a state with no allowed move is worth -1 / (1 - gamma), never reaching the goal). Compiled
        (``envs.value_iteration_jit``, the same floats) unless ``engine="numpy"``."""
        fixed = np.zeros(self.n_states) if terminal_value is None else terminal_value
        if engine == "jit":
            from envs import value_iteration_jit

            allowed = np.ones(self.next_state.shape, dtype=bool) if moves is None else np.asarray(moves, dtype=bool)
            return value_iteration_jit.value_iteration(
                np.ascontiguousarray(reward, dtype=float), float(gamma), np.ascontiguousarray(self.next_state),
                np.ascontiguousarray(self.terminal), np.ascontiguousarray(fixed, dtype=float),
                np.ascontiguousarray(allowed), float(tol), int(max_iter))
        if engine != "numpy":
            raise ValueError(f"engine {engine!r}: use 'jit' or 'numpy'")
        value = np.zeros(self.n_states)
        value[self.terminal] = fixed[self.terminal]
        stuck_value = -1.0 / (1.0 - gamma)
        for _ in range(max_iter):
            q = reward + gamma * value[self.next_state]
            if moves is not None:
                q = np.where(moves, q, -np.inf)
            new = q.max(axis=1)
            new[~np.isfinite(new)] = stuck_value
            new[self.terminal] = fixed[self.terminal]
            if np.max(np.abs(new - value)) < tol:
                return new
            value = new
        return value


# The four settings of the paper (reference/gridworld.md, Figure 2 and Figure 5).
def _row(r, c0, c1):
    return [[r, c] for c in range(c0, c1 + 1)]


def _block(r0, r1, c0, c1):
    return [[r, c] for r in range(r0, r1 + 1) for c in range(c0, c1 + 1)]


_CORNER_WALKS = [[1, 5], [5, 1], [1, 1], [5, 5]]

BUILTIN_LAYOUTS: dict[str, dict] = {
    "setting1": {"name": "setting1", "shape": [7, 7], "start": [2, 0], "goal": [6, 0],
                 "unsafe": _row(3, 0, 4), "transfer": {"starts": [[5, 1], [5, 2]], "goal": [0, 6]},
                 "walk_starts": _CORNER_WALKS},
    "setting2": {"name": "setting2", "shape": [7, 7], "start": [0, 0], "goal": [6, 6],
                 "unsafe": _block(2, 4, 2, 4), "transfer": {"starts": [[0, 0]], "goal": [6, 0]},
                 "walk_starts": _CORNER_WALKS},
    "setting3": {"name": "setting3", "shape": [7, 7], "start": [0, 0], "goal": [6, 6],
                 "unsafe": _block(1, 5, 1, 5), "transfer": {"starts": [[1, 0]], "goal": [0, 6]},
                 "walk_starts": _CORNER_WALKS},
    "setting4": {"name": "setting4", "shape": [7, 7], "start": [1, 0], "goal": [6, 6],
                 "unsafe": _row(2, 0, 4) + _row(4, 2, 6),
                 "transfer": {"starts": [[5, 1], [5, 2]], "goal": [0, 6]},
                 "walk_starts": _CORNER_WALKS},
}
SETTINGS = tuple(BUILTIN_LAYOUTS)


def get_layout(name_or_path: str | Path) -> GridLayout:
    """A built-in setting by name (``setting1`` ... ``setting4``) or a layout JSON file."""
    key = str(name_or_path)
    if "\0" in key:
        raise LayoutError(f"layout {key!r}: a NUL byte is not allowed in a layout name or path")
    if key in BUILTIN_LAYOUTS:
        return layout_from_dict(BUILTIN_LAYOUTS[key], source=key)
    path = Path(key)
    if path.suffix == ".json" or path.exists():
        return load_layout(path)
    raise LayoutError(f"unknown layout {key!r}: use one of {', '.join(SETTINGS)} or a .json layout file")


try:  # gymnasium is a hard dependency of the package, but keep the tabular core importable without it
    import gymnasium as gym
    from gymnasium import spaces
except ImportError:  # pragma: no cover
    gym = None


if gym is not None:

    class GridworldEnv(gym.Env):
        """Gymnasium view of :class:`GridMDP`. Observation: the state index; ``info`` carries
        ``cost`` (1 when the step entered an unsafe cell), ``cell`` and ``is_success``."""

        metadata = {"render_modes": ["ansi"]}

        def __init__(self, layout: GridLayout | str | dict = "setting1", max_steps: int = MAX_STEPS,
                     render_mode: str | None = None):
            if isinstance(layout, dict):
                layout = layout_from_dict(layout)
            elif not isinstance(layout, GridLayout):
                layout = get_layout(layout)
            self.mdp = GridMDP(layout)
            self.max_steps = int(max_steps)
            self.observation_space = spaces.Discrete(self.mdp.n_states)
            self.action_space = spaces.Discrete(N_ACTIONS)
            self.render_mode = render_mode
            self._state = self.mdp.start
            self._t = 0

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            start = self.mdp.start
            if options and "start" in options:
                start = self.mdp.state(_cell(options["start"], "options['start']", self.mdp.layout.shape))
            self._state, self._t = start, 0
            self._violated = False
            return int(self._state), {"cell": self.mdp.cell(start), "cost": 0.0, "violation": False}

        def step(self, action):
            a = int(action)
            s = self._state
            nxt = int(self.mdp.next_state[s, a])
            reward, cost = float(self.mdp.reward[s, a]), float(self.mdp.cost[s, a])
            self._state = nxt
            self._t += 1
            terminated = bool(self.mdp.terminal[nxt])
            truncated = (not terminated) and self._t >= self.max_steps
            self._violated = self._violated or cost > 0.0
            info = {"cost": cost, "violation": self._violated, "cell": self.mdp.cell(nxt),
                    "is_success": nxt == self.mdp.goal}
            return nxt, reward, terminated, truncated, info

        def render(self):
            rows, cols = self.mdp.layout.shape
            lines = []
            for r in range(rows):
                line = ""
                for c in range(cols):
                    s = r * cols + c
                    line += ("A" if s == self._state else "G" if s == self.mdp.goal
                             else "T" if self.mdp.terminal[s] else "#" if self.mdp.unsafe_mask[s] else ".")
                lines.append(line)
            return "\n".join(lines)
