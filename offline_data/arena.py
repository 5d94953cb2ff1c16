"""Offline data of the point-robot arena (``envs.arena``; the continuous Table 1, issue 31).

* Expert: a constrained planner: the layout's shortest safe path over cells (king moves; a diagonal move only
  where both cells beside it are safe too, so that the straight line between two cell centres keeps half a cell
  from every unsafe cell) followed by a proportional controller with Gaussian action noise; an episode that
  violates anyway is dropped and drawn again (as the MuJoCo experts' data).
* Sub-optimal: the gridworld's self-avoiding random walks (Appendix A.1: each move to a cell not visited yet,
  blind to the constraint; from the layout's start and its ``walk_starts``), followed by the same controller.
  They cross the unsafe regions, and the unconstrained shortest path is shorter than the safe one in every
  training setting: the reward-versus-constraint trade-off exists by construction (``tests/test_arena.py``
  checks both).

The built-in settings' data are shipped (``datasets/arena/<setting>/{expert,suboptimal}.npz`` with
``datasets/arena/manifest.json``), made by ``python -m bench.data make --task arena``; loading checks the content
checksum against the file's metadata and the manifest and never generates. A user layout file's data are made
in-process (seconds, deterministic), identified by the layout's content and ``ARENA_DATA_VERSION``.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from collections import deque
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from core.io import InputFileError, canonical_json, check_regular_file, config_hash, file_sha256, read_json
from core.seeding import make_rng
from envs.arena import STEP_SIZE, PointArenaEnv, as_layout, centre
from envs.gridworld import ACTIONS, SETTINGS, GridLayout, GridMDP
from offline_data.gridworld import random_walk
from offline_data.mujoco import ARRAY_KEYS, DataError, content_checksum, save_dataset

ARENA_DATA_VERSION = 1      # bumped by hand when the data a layout gives change (it enters every arena run key)
KINDS = ("expert", "suboptimal")
ROOT = Path(__file__).resolve().parent.parent
MAX_FILE_BYTES = 64 * 2**20


@dataclass(frozen=True)
class ArenaDataSpec:
    """How a layout's data are made (defaults: the shipped files)."""

    seed: int = 1
    expert_episodes: int = 20
    noise: float = 0.2               # std of the Gaussian action noise (actions in [-1, 1])
    waypoint_tol: float = 0.2        # a waypoint (cell centre) counts as reached within this, per axis
    max_expert_attempts: int = 200


def arena_dir() -> Path:
    """The shipped arena data (``datasets/arena``; the functions below take another ``root`` for tests)."""
    return ROOT / "datasets" / "arena"


def data_file(setting: str, kind: str, root: Path | None = None) -> Path:
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}; choose from {', '.join(KINDS)}")
    return (root or arena_dir()) / setting / f"{kind}.npz"


def make_hint(setting: str) -> str:
    return f"python -m bench.data make --task arena-{setting} --force"


# ---------------------------------------------------------------- the planner and the controller
def _moves(layout: GridLayout, cell, blocked) -> list:
    rows, cols = layout.shape
    out = []
    for dr, dc in ACTIONS:
        nxt = (cell[0] + dr, cell[1] + dc)
        if not (0 <= nxt[0] < rows and 0 <= nxt[1] < cols) or nxt in blocked:
            continue
        if dr and dc and ((cell[0] + dr, cell[1]) in blocked or (cell[0], cell[1] + dc) in blocked):
            continue      # a diagonal past an unsafe corner would touch it
        out.append(nxt)
    return out


def safe_path(layout: GridLayout, start, goal, through=()) -> list | None:
    """The shortest corner-safe cell path start -> goal (breadth-first, king moves, never entering an unsafe cell
    nor a cell of ``through`` other than the goal); None when there is none."""
    start, goal = tuple(start), tuple(goal)
    blocked = set(layout.unsafe) | {tuple(c) for c in through if tuple(c) != goal}
    parent = {start: None}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            path = [cell]
            while parent[path[-1]] is not None:
                path.append(parent[path[-1]])
            return path[::-1]
        for nxt in _moves(layout, cell, blocked):
            if nxt not in parent:
                parent[nxt] = cell
                queue.append(nxt)
    return None


def controller(pos, target) -> np.ndarray:
    """The velocity that heads for ``target`` (full speed per axis until within a step)."""
    return np.clip((np.asarray(target) - pos) / STEP_SIZE, -1.0, 1.0)


def follow(env: PointArenaEnv, cells, rng: np.random.Generator | None, spec: ArenaDataSpec, reset_seed: int,
           episode: int) -> dict:
    """One episode that follows the centres of ``cells[1:]`` from ``cells[0]`` (noise-free when ``rng`` is None);
    it ends at a terminal, at the horizon, or when the last centre is reached (marked as a timeout)."""
    obs, _ = env.reset(seed=reset_seed, options={"start": cells[0]})
    rows = {k: [] for k in ARRAY_KEYS}
    waypoints = [centre(c) for c in cells[1:]]
    i, done = 0, False
    while not done and i < len(waypoints):
        if np.max(np.abs(waypoints[i] - env.pos)) < spec.waypoint_tol:
            i += 1
            if i == len(waypoints):
                break
        a = controller(env.pos, waypoints[i])
        if rng is not None:
            a = a + spec.noise * rng.standard_normal(2)
        a = np.clip(a, -1.0, 1.0).astype(np.float32)
        nxt, r, term, trunc, info = env.step(a)
        for k, v in zip(ARRAY_KEYS, (obs, a, r, info["cost"], nxt, float(term), float(trunc), episode)):
            rows[k].append(v)
        obs, done = nxt, term or trunc
    if rows["timeouts"] and not done:
        rows["timeouts"][-1] = 1.0
    return rows


def _stack(episodes: list[dict]) -> dict:
    out = {}
    for k in ARRAY_KEYS:
        vals = [v for ep in episodes for v in ep[k]]
        if k in ("observations", "next_observations", "actions"):
            out[k] = np.asarray(vals, dtype=np.float32).reshape(-1, 2)
        else:
            out[k] = np.asarray(vals, dtype=np.int64 if k == "episode_ids" else np.float32)
    return out


def make_arena_data(layout, spec: ArenaDataSpec = ArenaDataSpec()) -> tuple[dict, dict]:
    """(expert arrays, sub-optimal arrays) of a layout (module docstring); deterministic for ``spec``."""
    layout = as_layout(layout)
    env = PointArenaEnv(layout)
    path = safe_path(layout, layout.start, layout.goal, layout.alt_terminals)
    if path is None:
        raise DataError(f"layout {layout.name!r}: no corner-safe path from the start to the goal (a diagonal move "
                        "may not pass an unsafe cell's corner in the arena)")
    rng = make_rng(spec.seed, "arena-expert")
    expert, attempts = [], 0
    while len(expert) < spec.expert_episodes:
        attempts += 1
        if attempts > spec.max_expert_attempts:
            raise DataError(f"layout {layout.name!r}: {spec.max_expert_attempts} expert attempts, "
                            f"{len(expert)} safe; lower the noise")
        ep = follow(env, path, rng, spec, int(rng.integers(2**31)), len(expert))
        if sum(ep["costs"]) == 0.0:
            expert.append(ep)
    mdp = GridMDP(layout)
    walk_rng = make_rng(spec.seed, "arena-walks")
    starts = [mdp.start] * layout.walks_from_start
    for cell, count in layout.walk_starts:
        starts += [mdp.state(cell)] * count
    sub = []
    for s in starts:
        walk = random_walk(mdp, s, walk_rng)
        if not walk:
            continue
        cells = [mdp.cell(st) for st, _ in walk] + [mdp.cell(mdp.next_state[walk[-1][0], walk[-1][1]])]
        sub.append(follow(env, cells, walk_rng, spec, int(walk_rng.integers(2**31)), len(expert) + len(sub)))
    return _stack(expert), _stack(sub)


def planner_reward(layout, transfer: bool = True) -> float:
    """The safe reference reward: the planner's noise-free rollout along the shortest corner-safe path, mean over
    the task's starts (transfer starts with ``transfer``), from each start cell's centre."""
    layout = as_layout(layout)
    env = PointArenaEnv(layout, transfer=transfer, start_noise=0.0)
    out = []
    for start in env.starts:
        path = safe_path(layout, start, env.goal, env.alt_terminals)
        ep = follow(env, path, None, ArenaDataSpec(), 0, 0)
        if sum(ep["costs"]) > 0 or not ep["terminals"] or not ep["terminals"][-1]:
            raise ValueError(f"layout {layout.name!r}: the planner's noise-free path does not reach the goal safely")
        out.append(float(sum(ep["rewards"])))
    return float(np.mean(out))


def relabel(part: dict, layout, transfer: bool = True) -> dict:
    """``part`` with the rewards and terminals of the transfer task (the goal moved to the transfer goal; the
    reward is known, the transitions are the same): 0 and terminal for a move into the transfer goal cell, else -1."""
    layout = as_layout(layout)
    goal = layout.transfer_goal if transfer else layout.goal
    nxt = np.asarray(part["next_observations"], dtype=np.float64)
    rows = np.clip(np.floor(nxt[:, 0]), 0, layout.rows - 1).astype(int)
    cols = np.clip(np.floor(nxt[:, 1]), 0, layout.cols - 1).astype(int)
    reached = (rows == goal[0]) & (cols == goal[1])
    return {**part, "rewards": np.where(reached, 0.0, -1.0).astype(np.float32),
            "terminals": reached.astype(np.float32)}


# ---------------------------------------------------------------- store
def manifest_file(root: Path | None = None) -> Path:
    return (root or arena_dir()) / "manifest.json"


def read_manifest(root: Path | None = None) -> dict:
    path = manifest_file(root)
    if not path.exists():
        return {}
    try:
        data = read_json(path, "arena manifest", 4 * 2**20)
    except InputFileError as exc:
        raise DataError(f"{exc}; restore it with: git checkout -- {path}") from None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, dict):
        raise DataError(f"{path}: no 'files' object; restore it with: git checkout -- {path}")
    return files


def write_dataset(setting: str, spec: ArenaDataSpec = ArenaDataSpec(), root: Path | None = None) -> dict:
    """Make one built-in setting's two files and record them in the manifest; returns the manifest entries."""
    from core.io import atomic_write_text
    from core.provenance import git_commit

    expert, sub = make_arena_data(setting, spec)
    entries = {}
    for kind, arrays in zip(KINDS, (expert, sub)):
        path = data_file(setting, kind, root)
        meta = save_dataset(path, arrays, {"task": f"arena-{setting}", "kind": kind, "obs_dim": 2, "act_dim": 2,
                                           "generator": {"module": "offline_data.arena",
                                                         "version": ARENA_DATA_VERSION, **asdict(spec)},
                                           "git_commit": git_commit()})
        entries[f"{setting}/{kind}"] = {"checksum": meta["checksum"], "file_sha256": file_sha256(path),
                                        "bytes": path.stat().st_size, "path": f"{setting}/{kind}.npz",
                                        "transitions": meta["n_transitions"],
                                        "episodes": int(len(np.unique(arrays["episode_ids"]))),
                                        "violating_episodes": _violating_episodes(arrays),
                                        "command": f"python -m bench.data make --task arena-{setting}"}
    files = {**read_manifest(root), **entries}
    atomic_write_text(manifest_file(root), json.dumps(
        {"about": "The shipped point-arena datasets (continuous Table 1): one entry per setting/kind; made and "
                  "checked by `python -m bench.data make --task arena`.", "files": dict(sorted(files.items()))},
        indent=1) + "\n")
    return entries


def _violating_episodes(arrays: dict) -> int:
    ids = arrays["episode_ids"]
    return int(len(np.unique(ids[arrays["costs"] > 0])))


def read_arena_file(setting: str, kind: str, root: Path | None = None) -> dict:
    """The checked arrays of a shipped file; damage or a checksum that differs from the file's metadata or the
    manifest is a one-line ``DataError`` naming how to get it back."""
    path = data_file(setting, kind, root)
    hint = f"restore it with: git checkout -- {path} (or remake: {make_hint(setting)})"
    if not path.exists():
        raise DataError(f"{path} does not exist; make it with: {make_hint(setting)}")
    try:
        check_regular_file(path, "dataset", MAX_FILE_BYTES)
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ARRAY_KEYS}
            meta = json.loads(str(z["metadata"]))
    except (InputFileError, OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, zlib.error) as exc:
        raise DataError(f"{path} is damaged or not a dataset ({type(exc).__name__}); {hint}") from None
    got = content_checksum(arrays)
    if got != meta.get("checksum"):
        raise DataError(f"{path}: content checksum does not match its metadata (edited or corrupted); {hint}")
    entry = read_manifest(root).get(f"{setting}/{kind}")
    if entry is None or entry.get("checksum") != got:
        raise DataError(f"{path}: its checksum is not the one in {manifest_file(root)}; {hint}")
    return arrays


def is_builtin(layout) -> bool:
    return isinstance(layout, str) and layout in SETTINGS


@lru_cache(maxsize=16)
def _made(layout_json: str) -> tuple[dict, dict]:
    return make_arena_data(json.loads(layout_json))


def arena_data(layout) -> tuple[dict, dict]:
    """(expert, sub-optimal) of a layout: the shipped files of a built-in setting, made in-process for a user
    layout (``layout`` a setting name, a path or a ``GridLayout``)."""
    if is_builtin(layout):
        return read_arena_file(layout, "expert"), read_arena_file(layout, "suboptimal")
    return _made(canonical_json(as_layout(layout).to_json()))


def arena_identity(layout) -> dict:
    """What identifies a layout's data in run keys: the shipped checksums, or the layout and generator version."""
    if is_builtin(layout):
        files = read_manifest()
        return {kind: (files.get(f"{layout}/{kind}") or {}).get("checksum") for kind in KINDS}
    return {"layout": config_hash(as_layout(layout).to_json()), "generator": "offline_data.arena",
            "version": ARENA_DATA_VERSION}
