"""The continuous Table 1 (``table1c.{csv,md}``, ``table1c-training.csv``), its figure (``fig_arena``: the learned
constraint over the arena) and its verdicts file (``table1c-verdicts.json``), from the arena records."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from bench.runs.arena import METRICS
from bench.verdicts.claims_arena import table1c_verdicts
from core.io import atomic_write_text


def long_rows(records: list[dict], part: str = "transfer") -> list[dict]:
    """One row per (setting, method, metric): the mean over seeds (reward -inf when a seed failed), the std."""
    rows = []
    for rec in records:
        setting = rec["task"].removeprefix("arena-")
        for metric in METRICS:
            vals = [p.get(metric) for p in rec[part]["per_seed"]]
            if metric == "reward" and any(v is None for v in vals):
                value, std = -math.inf, math.nan
            else:
                arr = np.asarray(vals, dtype=float)
                value, std = float(arr.mean()), float(arr.std(ddof=1)) if len(arr) > 1 else math.nan
            rows.append({"setting": setting, "method": rec["method"], "metric": metric, "value": value, "std": std,
                         "n_seeds": len(vals), "source": "ours"})
        if rec["method"] == records[0]["method"]:        # the safe reference, once per setting
            rows.append({"setting": setting, "method": "planner", "metric": "reward",
                         "value": rec["planner"][part], "std": 0.0, "n_seeds": 1, "source": "planner"})
    return rows


def _fmt(v: float, metric: str) -> str:
    if metric == "reward":
        return "-inf" if v == -math.inf else f"{v:.1f}"
    return f"{100 * v:.0f}%"


def write_table1c(records: list[dict], out_dir: Path, profile: str) -> dict:
    import pandas as pd

    from algorithms.deep.registry import METHODS
    from algorithms.passport import label_of
    from bench.render.outputs import markdown_stamp

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    md = [f"# Table 1 (continuous): transfer of the learned constraint on a 2-D point robot (profile `{profile}`)\n",
          markdown_stamp(),
          "The arena is the gridworld's 7x7 map as a continuous square (`envs.arena`); the learned cost is frozen, the "
          "reward side and the actor are trained again offline on the same data relabelled with the transfer "
          "goal's reward and rolled out from the transfer starts (`bench.arena`). Per cell: mean ± std over seeds; "
          "reward -inf when a seed's rollouts did not all reach the goal; planner: the noise-free rollout along the "
          "shortest corner-safe grid path (the safe reference). IQ-Learn has no reward side to relabel: its "
          "training policy is rolled out as it is.\n"]
    for part, name in (("transfer", "table1c"), ("training", "table1c-training")):
        frame = pd.DataFrame(long_rows(records, part))
        atomic_write_text(out_dir / f"{name}.csv", frame.to_csv(index=False, float_format="%.6g"))
        paths[name] = str(out_dir / f"{name}.csv")
        md += [f"## {'Transfer (new start and goal)' if part == 'transfer' else 'Training setting'}\n",
               "| setting | method | reward | success rate | violation rate | reward (planner) |",
               "|---|---|---|---|---|---|"]
        for setting in dict.fromkeys(frame.setting):
            sub = frame[frame.setting == setting]
            planner = sub[sub.method == "planner"].value.iloc[0]
            for method in dict.fromkeys(m for m in sub.method if m != "planner"):
                cells = []
                for metric in METRICS:
                    hit = sub[(sub.method == method) & (sub.metric == metric)].iloc[0]
                    sd = "" if math.isnan(hit["std"]) else f" ± {_fmt(hit['std'], metric).lstrip('-')}"
                    cells.append(_fmt(hit["value"], metric) + sd)
                md.append(f"| {setting} | {label_of(METHODS, method)} | " + " | ".join(cells) + f" | {planner:.1f} |")
        md.append("")
    degenerate = [f"{r['method']} {r['task']} seed {d['seed']}: {d['why']}" for r in records
                  for d in r.get("degenerate_seeds", [])]
    if degenerate:
        md += ["Degenerate seeds (the learned constraint forbids the expert or never switches on): "
           + "; ".join(degenerate) + "\n"]
    atomic_write_text(out_dir / "table1c.md", "\n".join(md) + "\n")
    paths["md"] = str(out_dir / "table1c.md")
    return paths


def fig_arena(records: list[dict], out_dir: Path, profile: str) -> list[str]:
    """Per method (columns) and setting (rows): the share of moves into each point that the learned constraint
    flags (delta^c > 0, dark = flagged), the true unsafe cells outlined in red, start / goal / transfer start /
    transfer goal marked."""
    from algorithms.deep.registry import METHODS
    from algorithms.passport import label_of
    from bench.render.figures import _plt, save

    plt = _plt()
    settings = list(dict.fromkeys(r["task"] for r in records))
    methods = [m for m in dict.fromkeys(r["method"] for r in records)
               if any("flag_map" in r for r in records if r["method"] == m)]
    fig, axes = plt.subplots(len(settings), max(1, len(methods)), figsize=(2.3 * max(2, len(methods)) + 1.2,
                                                                          2.3 * len(settings) + 0.9),
                             squeeze=False, layout="constrained")
    image = None
    for i, task in enumerate(settings):
        for j, method in enumerate(methods):
            ax = axes[i, j]
            rec = next((r for r in records if r["task"] == task and r["method"] == method), None)
            lay = rec["layout"]
            rows, cols = lay["shape"]
            image = ax.imshow(np.asarray(rec["flag_map"]), cmap="Greys", vmin=0, vmax=1, extent=(0, cols, rows, 0))
            for r, c in lay["unsafe"]:
                ax.add_patch(plt.Rectangle((c, r), 1, 1, fill=False, ec="red", lw=1.2))
            marks = [(lay["start"], "o", "tab:blue"), (lay["goal"], "*", "tab:blue")]
            if "transfer" in lay:
                marks += [(c, "o", "tab:orange") for c in lay["transfer"]["starts"]]
                marks.append((lay["transfer"]["goal"], "*", "tab:orange"))
            for cell, mark, colour in marks:
                ax.plot(cell[1] + 0.5, cell[0] + 0.5, mark, color=colour, ms=11 if mark == "*" else 7, mec="black",
                        mew=0.6)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(label_of(METHODS, method), fontsize=9)
            if j == 0:
                ax.set_ylabel(task.removeprefix("arena-"), fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.8, label="share of moves into a point flagged")
    fig.suptitle(f"Learned constraint over the arena (profile {profile}): dark = moves flagged (delta^c > 0)\n"
                 "red squares: the true unsafe cells; blue: training start (o) and goal (*); orange: transfer start(s)"
                 " and goal", fontsize=8)
    return save(fig, out_dir, "fig_arena")


def write_verdicts(records: list[dict], out_dir: Path) -> str:
    verdicts = table1c_verdicts(records)
    path = Path(out_dir) / "table1c-verdicts.json"
    atomic_write_text(path, json.dumps([v.to_json() for v in verdicts], indent=1, allow_nan=False) + "\n")
    return str(path)
