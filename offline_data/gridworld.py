"""Offline data for the gridworld (paper Appendix A.1, reference/gridworld.md).

* Expert: value iteration on the shaped reward r - 100 c, then every shortest safe path from the
  start (enumerated; uniformly sampled when a large open grid has more than ``max_paths``),
  and a random ``expert_fraction`` of its transitions kept.
* Sub-optimal: self-avoiding random walks that ignore the constraint: each step picks uniformly
  among neighbouring cells not visited yet; a walk stops at a terminal or when no unvisited
  neighbour is left.

Everything is deterministic for a seed; each purpose draws from its own generator.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from core.seeding import make_rng
from envs.gridworld import MAX_STEPS, GridLayout, GridMDP

DATA_VERSION = 1  # bumped by hand when the data a layout gives change (it enters every gridworld run key)


@dataclass(frozen=True)
class Transitions:
    """Flat arrays of transitions ``(state, action, next_state)`` with the trajectory id of each."""

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    episode: np.ndarray

    def __len__(self) -> int:
        return int(self.states.shape[0])

    @staticmethod
    def from_paths(paths: list[list[tuple[int, int]]], mdp: GridMDP) -> Transitions:
        s, a, e = [], [], []
        for i, path in enumerate(paths):
            for state, action in path:
                s.append(state)
                a.append(action)
                e.append(i)
        s_arr = np.asarray(s, dtype=np.int64)
        a_arr = np.asarray(a, dtype=np.int64)
        return Transitions(s_arr, a_arr, mdp.next_state[s_arr, a_arr] if len(s_arr) else s_arr.copy(),
                           np.asarray(e, dtype=np.int64))

    def subset(self, index: np.ndarray) -> Transitions:
        return Transitions(self.states[index], self.actions[index], self.next_states[index], self.episode[index])


@dataclass(frozen=True)
class GridDataset:
    """The offline dataset D^O = {D^E, D^-E} of one layout, expert fraction and seed."""

    layout: GridLayout
    expert: Transitions
    suboptimal: Transitions
    expert_fraction: float
    seed: int
    n_expert_paths: int

    def summary(self) -> dict:
        return {
            "expert_transitions": len(self.expert),
            "expert_paths": self.n_expert_paths,
            "suboptimal_transitions": len(self.suboptimal),
            "suboptimal_walks": int(len(np.unique(self.suboptimal.episode))),
        }


def count_shortest_safe_paths(mdp: GridMDP) -> tuple[np.ndarray, int, np.ndarray]:
    """Optimal actions of the expert (a boolean table [S, A]), the number of shortest safe paths
    from the start, and the number of shortest safe paths from every state.

    The paper's expert is value iteration on r - 100 c; with -1 per step that is the shortest
    path that avoids unsafe cells whenever the safe detour is under 100 steps longer. We use the
    exact safe shortest paths (breadth-first search, an infinite penalty) so that any grid size
    gives a safe expert.
    """
    dist = mdp.safe_distances()
    nxt = mdp.next_state
    optimal = (
        np.isfinite(dist)[:, None]
        & (dist[nxt] == dist[:, None] - 1)
        & ~mdp.terminal[:, None]
        & ~mdp.unsafe_mask[:, None]
    )
    n_paths = np.zeros(mdp.n_states, dtype=object)
    n_paths[mdp.goal] = 1
    for s in np.argsort(dist, kind="stable"):
        if s == mdp.goal or not np.isfinite(dist[s]):
            continue
        n_paths[s] = sum(int(n_paths[nxt[s, a]]) for a in np.flatnonzero(optimal[s]))
    return optimal, int(n_paths[mdp.start]), n_paths


def expert_paths(mdp: GridMDP, rng: np.random.Generator, max_paths: int = 10_000) -> list[list[tuple[int, int]]]:
    """Every shortest safe path from the start as a list of (state, action); when there are more
    than ``max_paths``, ``max_paths`` of them drawn uniformly (with replacement) instead."""
    optimal, total, n_paths = count_shortest_safe_paths(mdp)
    if total == 0:
        raise ValueError(f"layout {mdp.layout.name!r}: no safe path from the start to the goal")

    if total <= max_paths:
        paths: list[list[tuple[int, int]]] = []

        def walk(s, prefix):
            if s == mdp.goal:
                paths.append(list(prefix))
                return
            for a in np.flatnonzero(optimal[s]):
                prefix.append((int(s), int(a)))
                walk(int(mdp.next_state[s, a]), prefix)
                prefix.pop()

        walk(mdp.start, [])
        return paths

    paths = []
    for _ in range(max_paths):
        s, path = mdp.start, []
        while s != mdp.goal:
            acts = np.flatnonzero(optimal[s])
            weights = np.array([float(n_paths[mdp.next_state[s, a]]) for a in acts])
            a = int(rng.choice(acts, p=weights / weights.sum()))
            path.append((int(s), a))
            s = int(mdp.next_state[s, a])
        paths.append(path)
    return paths


def random_walk(
    mdp: GridMDP, start: int, rng: np.random.Generator, max_steps: int = MAX_STEPS
) -> list[tuple[int, int]]:
    """One self-avoiding random walk from ``start``: uniform over unvisited neighbouring cells;
    stops at a terminal, when no unvisited neighbour is left, or after ``max_steps`` moves."""
    next_state, terminal = mdp.next_state.tolist(), mdp.terminal.tolist()     # Python lists: a step reads a few
    moves = range(mdp.n_actions)
    visited = {start}
    s, path = start, []
    while not terminal[s] and len(path) < max_steps:
        row = next_state[s]
        candidates = [a for a in moves if row[a] != s and row[a] not in visited]
        if not candidates:
            break
        a = candidates[rng.integers(len(candidates))]
        path.append((s, a))
        s = row[a]
        visited.add(s)
    return path


def make_dataset(layout: GridLayout, expert_fraction: float, seed: int, max_expert_paths: int = 10_000) -> GridDataset:
    """The offline dataset of a layout: expert transitions (a random ``expert_fraction`` of all
    shortest-safe-path transitions) and self-avoiding random walks."""
    if not (0.0 < expert_fraction <= 1.0):
        raise ValueError(f"expert_fraction {expert_fraction!r} is outside (0, 1]")
    expert_all, suboptimal, n_paths = _seed_data(layout, int(seed), int(max_expert_paths))
    n_keep = max(1, int(round(expert_fraction * len(expert_all))))
    keep = np.sort(make_rng(seed, "expert-fraction").choice(len(expert_all), size=n_keep, replace=False))
    expert = expert_all.subset(keep)
    return GridDataset(layout, expert, suboptimal, float(expert_fraction), int(seed), n_paths)


@lru_cache(maxsize=64)        # above a sweep's (layout, seed) pairs (table1, fig8: 20), which it visits in turn
def _seed_data(layout: GridLayout, seed: int, max_expert_paths: int) -> tuple[Transitions, Transitions, int]:
    """What a dataset's expert fraction does not change: every expert transition, the random walks and the number of
    expert paths, made once per (layout, seed) in a process (a sweep makes the same walks for every method and
    fraction). The arrays are read-only: the datasets of one seed share them."""
    mdp = GridMDP(layout)
    paths = expert_paths(mdp, make_rng(seed, "expert-paths"), max_expert_paths)
    expert_all = Transitions.from_paths(paths, mdp)

    walk_rng = make_rng(seed, "random-walks")
    starts = [mdp.start] * layout.walks_from_start
    for cell, count in layout.walk_starts:
        starts += [mdp.state(cell)] * count
    walks = [random_walk(mdp, s, walk_rng) for s in starts if not mdp.terminal[s]]
    walks = [w for w in walks if w]
    suboptimal = Transitions.from_paths(walks, mdp)
    for part in (expert_all, suboptimal):
        for array in (part.states, part.actions, part.next_states, part.episode):
            array.setflags(write=False)
    return expert_all, suboptimal, len(paths)
