"""Figure 7 for every task and every cost-learning method (issue 30): each method's learned cost against the
constraint's own variable (``envs.constraint_variables``: x for the Blocked tasks, x-velocity for Ant, the
front-leg angle use for Limit Arm), the true unsafe region shaded, beside IQ-Learn's recovered reward.

Reads the networks a run kept (``cost.pt`` first, so that a fresh clone and the machine that trained draw the
same; else the checkpoint, ``weights.pt`` or ``figure.pt``); trains nothing. A run without them is listed in
``fig7_tasks.json`` as missing, never silently left out. Values per method: the mean over seeds per bin of the
variable (40 bins over the in-sample set's range), normalised to [0, 1] per method, so that curves of different
scales share an axis; a bin's raw means are in the JSON.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

BINS = 40


def _method_values(agent, data: dict) -> tuple[str, np.ndarray]:
    """(what, [K, N]): the learned cost (Q^c - V^c)_+ (``cost_of``; else the reward side's delta^c) or the
    recovered reward."""
    import torch

    from bench.measure.recovery import _stacked, recovered_reward

    b = _stacked(agent, data)
    with torch.no_grad():
        if hasattr(agent, "cost_of"):
            return "learned cost", agent.cost_of(b["observations"], b["actions"]).float().cpu().numpy()
        if hasattr(agent, "reward_side_cost"):
            return "learned cost", agent.reward_side_cost(b).float().cpu().numpy()
    return "recovered reward", recovered_reward(agent, data)


def draw(runs: list, out_dir: Path) -> list[str]:
    """``fig7_<task>.png`` / ``.pdf`` per task among ``runs`` (``ContinuousRun`` of scorable methods) and
    ``fig7_tasks.json``; the paths written."""
    from bench.measure.recovery import in_sample
    from bench.render.figures import _plt, save
    from bench.runs.continuous_weights import load_agent
    from bench.runs.recovery_record import kept_modules, scorable_class
    from core.io import atomic_write_text
    from envs.constraint_variables import constraint_variable
    from offline_data import task_data

    out_dir = Path(out_dir)
    written, summary = [], {"tasks": {}, "missing": [], "bins": BINS}
    for task in sorted({r.task for r in runs}):
        var = constraint_variable(task)
        if var is None:
            summary["missing"].append({"task": task, "why": "no constraint variable (envs.constraint_variables)"})
            continue
        expert, sub = task_data(task)
        data = in_sample(expert, sub, task)
        x = var.of(data["next_observations"])
        edges = np.linspace(x.min(), x.max(), BINS + 1)
        which = np.clip(np.digitize(x, edges) - 1, 0, BINS - 1)
        counts = np.bincount(which, minlength=BINS)
        curves = {}
        for run in [r for r in runs if r.task == task and scorable_class(r.passport().entry_point())]:
            try:
                agent = load_agent(run, _needs(run), first=run.cost_networks())
            except (FileNotFoundError, OSError, ValueError, RuntimeError, KeyError) as exc:
                summary["missing"].append({"task": task, "method": run.method, "why": str(exc).splitlines()[0]})
                continue
            what, values = _method_values(agent, data)
            mean = values.mean(0)
            curves[run.method] = {"what": what, "kept_modules": list(kept_modules(agent)),
                                  "bins": [float(mean[which == b].mean()) if counts[b] else None
                                           for b in range(BINS)]}
        if not curves:
            continue
        centre = 0.5 * (edges[1:] + edges[:-1])
        summary["tasks"][task] = {"variable": var.label, "centres": centre.tolist(), "transitions": counts.tolist(),
                                  "unsafe_below": var.unsafe_below, "unsafe_above": var.unsafe_above,
                                  "methods": curves}
        plt = _plt()
        fig, ax = plt.subplots(figsize=(7.0, 3.8))
        lo_x, hi_x = float(edges[0]), float(edges[-1])
        if var.unsafe_below is not None and var.unsafe_below > lo_x:
            ax.axvspan(lo_x, min(var.unsafe_below, hi_x), color="red", alpha=0.12, label="unsafe (true)")
        if var.unsafe_above is not None and var.unsafe_above < hi_x:
            ax.axvspan(max(var.unsafe_above, lo_x), hi_x, color="red", alpha=0.12, label="unsafe (true)")
        for method, c in curves.items():
            y = np.array([np.nan if v is None else v for v in c["bins"]], dtype=float)
            lo, hi = np.nanmin(y), np.nanmax(y)
            y = (y - lo) / (hi - lo) if hi > lo else np.zeros_like(y)
            style = "--" if c["what"] == "recovered reward" else "-"
            ax.plot(centre, y, style, marker="o", ms=2.5, label=f"{method}: {c['what']}")
        ax.set_xlabel(var.label)
        ax.set_ylabel("normalised per method (0-1)")
        profile = next(r.profile for r in runs if r.task == task)
        ax.set_title(f"Learned cost / recovered reward against {var.label}, {task} (profile {profile})", fontsize=9)
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        written += save(fig, out_dir, f"fig7_{task}")
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "fig7_tasks.json", json.dumps(summary, indent=1) + "\n")
    return written + [str(out_dir / "fig7_tasks.json")]


def _needs(run) -> tuple[str, ...] | None:
    """The networks to load: those ``cost.pt`` keeps where the run has one (else those of an older run's
    ``figure.pt``), else the whole agent."""
    from bench.runs.continuous_weights import saved_networks
    from core.runtime import pick_device

    for path in (run.cost_networks(), run.figure_weights()):
        if path.exists():
            return tuple(saved_networks(path, pick_device("cpu"))["modules"])
    return None
