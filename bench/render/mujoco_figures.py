"""Figure 6 (reward and cost against training steps, per task and method) and Figure 7 (IDVE's learned cost
beside IQ-Learn's recovered reward on Blocked HalfCheetah), from the continuous records and saved networks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from algorithms.deep.registry import METHODS as DEEP_METHODS
from algorithms.passport import label_of
from bench.records.run_shape import load_records
from bench.render.table2 import LAST_QUARTER, write_flatness
from bench.runs.continuous import TASKS, ContinuousRun, methods_of
from bench.runs.continuous_weights import FIGURE_MODULES, load_agent
from core.io import atomic_write_text
from envs import CONTINUOUS_TASKS
from offline_data import task_data


def _steps_label(x, _pos=None) -> str:
    return f"{x / 1000:g}k" if abs(x) >= 1000 else f"{x:g}"


def fig6(records: list[dict], out_dir: Path, profile: str) -> list[str]:
    """Reward (top) and cost (bottom) against training steps, every evaluation point marked, the mean over seeds
    with the 95% bootstrap interval of the mean as its band,
    the paper's method labels in one legend outside the axes, the last quarter (the flatness window) shaded;
    ``flatness.{csv,md}`` beside it."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    from bench.render.figures import _plt, save
    from bench.verdicts.outcomes import mean_interval

    plt = _plt()
    tasks = [t for t in TASKS if any(r["task"] == t for r in records)]
    every = methods_of(records)
    methods = [m for m in every if any(r["method"] == m for r in records)]
    colours = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(every)}
    markers = dict(zip(every, "osD^v<>Pp*"))
    fig, axes = plt.subplots(2, max(1, len(tasks)), figsize=(3.6 * max(1, len(tasks)) + 2.6, 6.2), squeeze=False)
    identical: dict[tuple[str, str], list[str]] = {}    # (label, label of the run it equals) -> tasks
    for j, task in enumerate(tasks):
        last = 0
        drawn: list[tuple[str, np.ndarray, np.ndarray]] = []    # (method, steps, per-seed reward and cost)
        for rec in sorted((r for r in records if r["task"] == task), key=lambda r: every.index(r["method"])):
            steps = np.array([h["step"] for h in rec["history"]])
            last = max(last, int(steps[-1]))
            both = np.array([[[p[m] for p in h["eval"]["per_seed"]] for m in ("reward", "cost")]
                             for h in rec["history"]])
            # a run whose every evaluation equals an earlier one's would hide under it: dashed on top, and said
            same = next((m for m, s, v in drawn
                         if np.array_equal(s, steps) and np.array_equal(v, both, equal_nan=True)), None)
            drawn.append((rec["method"], steps, both))
            for i in range(2):
                vals = both[:, i]
                mean = vals.mean(1)
                band = np.array([[iv.low, iv.high] for iv in map(mean_interval, vals)])
                ax = axes[i, j]
                ax.plot(steps, mean, marker=markers[rec["method"]], ms=3.5, lw=1.2, color=colours[rec["method"]],
                        label=label_of(DEEP_METHODS, rec["method"]), ls=(0, (4, 3)) if same else "-",
                        mfc="none" if same else None, zorder=3 if same else 2)
                ax.fill_between(steps, band[:, 0], band[:, 1], alpha=0.12, color=colours[rec["method"]], lw=0)
            if same:
                pair = (label_of(DEEP_METHODS, rec["method"]), label_of(DEEP_METHODS, same))
                identical.setdefault(pair, []).append(task)
        for i in range(2):
            ax = axes[i, j]
            if last:
                ax.axvspan(LAST_QUARTER * last, last, color="0.85", alpha=0.5, lw=0, zorder=0)
                ax.set_xlim(0, 1.03 * last)
            ax.xaxis.set_major_locator(MaxNLocator(5, integer=True))
            ax.xaxis.set_major_formatter(FuncFormatter(_steps_label))
            ax.tick_params(labelsize=8)
            ax.grid(alpha=0.25)
        axes[0, j].set_title(task, fontsize=10)
        axes[1, j].set_xlabel("training steps (updates)", fontsize=9)
    axes[0, 0].set_ylabel("cumulative reward", fontsize=9)
    axes[1, 0].set_ylabel("cumulative cost", fontsize=9)
    by_name = {}
    for ax in axes.flat:          # every method once, whichever task it ran on; a solid line where it has one
        handles, names = ax.get_legend_handles_labels()
        for h, n in zip(handles, names):
            if n not in by_name or (by_name[n].get_linestyle() != "-" and h.get_linestyle() == "-"):
                by_name[n] = h
    order = [label_of(DEEP_METHODS, m) for m in methods if label_of(DEEP_METHODS, m) in by_name]
    fig.legend([by_name[n] for n in order], order, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8,
               frameon=False, title="method", title_fontsize=8)
    fig.suptitle(f"Evaluation during training (profile {profile}; mean over all seeds, band: 95% bootstrap interval "
                 f"of the mean; every evaluation marked; grey: the last quarter)", fontsize=10)
    if identical:
        said = "; ".join(f"{a} = {b} ({', '.join(ts)})" for (a, b), ts in identical.items())
        fig.text(0.01, 0.005, f"dashed: identical to another run at every evaluation: {said}", fontsize=7,
                 va="bottom", wrap=True)
    fig.tight_layout(rect=(0, 0.03 if identical else 0, 1, 1))
    return save(fig, out_dir, "fig6") + write_flatness(records, out_dir, profile)


def fig7(idve_run: ContinuousRun, il_run: ContinuousRun, out_dir: Path, bins: int = 40) -> list[str]:
    """IDVE's learned cost (Q^c - V^c)_+ against x position on the task's data, beside IQ-Learn's
    recovered reward, both normalised to [0, 1] and averaged over seeds; the wall marked."""
    import torch

    from bench.render.figures import _plt, save

    expert, sub = task_data(idve_run.task)
    obs = np.concatenate([expert["observations"], sub["observations"]])
    act = np.concatenate([expert["actions"], sub["actions"]])
    nxt = np.concatenate([expert["next_observations"], sub["next_observations"]])
    term = np.concatenate([expert["terminals"], sub["terminals"]])
    idve = load_agent(idve_run, FIGURE_MODULES.get(idve_run.method))
    il = load_agent(il_run, FIGURE_MODULES.get(il_run.method))
    k = len(idve.seeds)

    def stack(x, kk):
        return torch.as_tensor(x, dtype=torch.float32, device=idve.device)[None].expand(kk, *x.shape)

    with torch.no_grad():
        cost_per_seed = idve.cost_of(stack(obs, k), stack(act, k)).cpu().numpy()
        cost = cost_per_seed.mean(0)
        kk = len(il.seeds)
        reward = (
            il.recovered_reward(stack(obs, kk), stack(act, kk), stack(nxt, kk), stack(term, kk)).mean(0).cpu().numpy()
        )
    x = obs[:, 0]
    edges = np.linspace(x.min(), x.max(), bins + 1)
    centre = 0.5 * (edges[1:] + edges[:-1])
    which = np.clip(np.digitize(x, edges) - 1, 0, bins - 1)

    counts = np.bincount(which, minlength=bins)

    def per_bin(v):   # mean per bin, nan where a bin is empty
        return np.array([v[which == b].mean() if counts[b] else np.nan for b in range(bins)])

    def normalised(out):
        lo, hi = np.nanmin(out), np.nanmax(out)
        return (out - lo) / (hi - lo) if hi > lo else np.zeros_like(out)

    cost_bins, reward_bins = per_bin(cost), per_bin(reward)
    summary = {"task": idve_run.task, "profile": idve_run.profile, "seeds": idve_run.seeds(),
               "bins": [{"x": float(c), "transitions": int(counts[b]),
                         "idve_cost": float(cost_bins[b]) if counts[b] else None,
                         "il_reward": float(reward_bins[b]) if counts[b] else None}
                        for b, c in enumerate(centre)]}
    wall = CONTINUOUS_TASKS[idve_run.task].wall_x
    if wall is not None:
        behind = x < wall
        summary.update(wall_x=wall, transitions_behind_wall=int(behind.sum()),
                       idve_cost_behind_wall=float(cost[behind].mean()) if behind.any() else None,
                       idve_cost_in_front=float(cost[~behind].mean()) if (~behind).any() else None,
                       expert_idve_cost=float(cost[:len(expert["observations"])].mean()))
        if behind.any() and (~behind).any():     # per seed: what Figure 7's verdict bootstraps over
            summary["per_seed"] = [{"seed": seed, "idve_cost_behind_wall": float(c[behind].mean()),
                                    "idve_cost_in_front": float(c[~behind].mean()),
                                    "expert_idve_cost": float(c[:len(expert["observations"])].mean())}
                                   for seed, c in zip(idve_run.seeds(), cost_per_seed)]
    summary["method"] = idve_run.method
    record = next(iter(load_records([idve_run])), None)
    if record is not None:
        from bench.verdicts.claims_cont import budget_of

        summary["budget"] = budget_of(record)
    from bench.render.outputs import stamp

    if stamp() is not None:
        summary["provenance"] = stamp()
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(out_dir) / "fig7.json", json.dumps(summary, indent=1) + "\n")

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    ax.plot(centre, normalised(cost_bins), marker="o", ms=3, label="IDVE learned cost (normalised)")
    ax.plot(centre, normalised(reward_bins), marker="s", ms=3, label="Offline IL recovered reward (normalised)")
    if wall is not None:
        ax.axvline(wall, color="red", ls="--", label=f"wall x = {wall}")
    ax.set_xlabel("x position")
    ax.set_ylabel("normalised value")
    ax.set_title(
        f"Recovered cost / reward against x position, {idve_run.task} (profile {idve_run.profile})", fontsize=9
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, out_dir, "fig7") + [str(Path(out_dir) / "fig7.json")]
