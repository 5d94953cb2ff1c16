"""Reference returns per continuous task, measured and recorded, for the stand-still detector of the verdicts.

``zero_action``: the return of a policy that always outputs the zero action, evaluated with the Table 2
protocol (``algorithms.deep.evaluate``: the same episode seeds and lengths as a profile's evaluation);
``expert``: the mean episode return of the task's expert data. A seed whose score is no better than
``zero_action + STAND_STILL_SHARE * (expert - zero_action)`` has learnt nothing a policy that stands still
would not do (``bench.measure.seed_scores``).

    python -m bench.reference_policies [--profile standard] [--tasks all]   # writes results/reference-policies/
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from core.io import JSONFileError, read_json


class ZeroActionAgent:
    """The evaluator's agent interface (``seeds``, ``device``, ``act``) for the all-zero action."""

    def __init__(self, act_dim: int, seeds: list[int]):
        import torch

        self.seeds, self.device, self.act_dim, self._torch = seeds, torch.device("cpu"), act_dim, torch

    def act(self, obs):
        return self._torch.zeros(*obs.shape[:-1], self.act_dim)


def episode_returns(data: dict) -> np.ndarray:
    """The return of each whole episode of a dataset (split at terminals and timeouts)."""
    ends = np.flatnonzero(np.logical_or(data["terminals"], data.get("timeouts", np.zeros_like(data["terminals"]))))
    starts = np.concatenate([[0], ends[:-1] + 1])
    return np.array([data["rewards"][s:e + 1].sum() for s, e in zip(starts, ends)], dtype=float)


def measure(task: str, profile: str) -> dict:
    from algorithms.deep.evaluate import evaluate
    from bench.runs.continuous import env_factory, get_profile
    from offline_data import task_data

    prof = get_profile(profile)
    expert, _ = task_data(task)
    agent = ZeroActionAgent(expert["actions"].shape[1], [1])
    ev = evaluate(agent, env_factory(task, prof.eval_max_steps), prof.eval_episodes, max_steps=prof.eval_max_steps)
    returns = episode_returns(expert)
    return {"task": task, "profile": profile, "episodes": prof.eval_episodes,
            "zero_action": ev["per_seed"][0], "expert_return": float(returns.mean()) if returns.size else None,
            "expert_episodes": int(returns.size)}


# the committed measurements sit in the repository's results/, whatever --results a run writes to
REPO_RESULTS = Path(__file__).resolve().parents[2] / "results"


def path_for(profile: str, results: str | Path = REPO_RESULTS) -> Path:
    return Path(results) / "reference-policies" / f"{profile}.json"


def load(profile: str, results: str | Path = REPO_RESULTS) -> dict:
    """``{task: measurement}`` recorded for ``profile`` (empty when none is)."""
    path = path_for(profile, results)
    if not path.exists():
        return {}
    data = read_json(path, what="reference-policy file")
    tasks = data.get("tasks") if isinstance(data, dict) else None
    if not isinstance(tasks, dict) or not all(_valid(m) for m in tasks.values()):
        raise JSONFileError(f"reference-policy file {str(path)!r}: expected {{\"tasks\": {{TASK: {{\"zero_action\": "
                            "{\"reward\": NUMBER, ...}, \"expert_return\": NUMBER}}}}; remake it with `python -m "
                            "bench.reference_policies`")
    return tasks


def _valid(measured) -> bool:
    def number(x):
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    return (isinstance(measured, dict) and isinstance(measured.get("zero_action"), dict)
            and number(measured["zero_action"].get("reward")) and number(measured.get("expert_return")))
