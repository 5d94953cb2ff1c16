"""Table 2 (``table2.{csv,md,tex}``: per task and method the last-K seed scores beside the paper's) and the
flatness table (``flatness.{csv,md}``: is each run's last quarter flat?), from the continuous records."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from algorithms.deep.registry import METHODS as DEEP_METHODS
from algorithms.passport import label_of
from bench.runs.continuous import TASKS, methods_of
from core.io import atomic_write_text

METRICS = ("reward", "cost", "feasible_reward", "violation_rate")


def table_rows(records: list[dict], k: int | None = None) -> list[dict]:
    """Long rows (task, method, metric, value, std, n_seeds, profile, source, ci_low, ci_high, n_total, last_k): per
    seed the mean of its last ``k`` evaluations (``bench.measure.seed_scores``), its degenerate seeds left out; value
    the
    mean over the kept seeds, std with ddof = 1, ci the seeded 95% bootstrap interval of the mean."""
    from bench.measure.seed_scores import LAST_K, reference_of, scores_of, std1
    from bench.runs.reference_policies import load
    from bench.verdicts.outcomes import mean_interval

    k = k or LAST_K
    rows = []
    refs: dict = {}
    for rec in records:
        if rec["profile"] not in refs:
            refs[rec["profile"]] = load(rec["profile"])
        s = scores_of(rec, reference_of(refs[rec["profile"]].get(rec["task"])), k)
        for m in METRICS:
            vals = s.scores[m]
            iv = mean_interval(vals) if vals else None
            rows.append({"task": rec["task"], "method": rec["method"], "metric": m,
                         "value": iv.value if iv else math.nan, "std": std1(vals), "n_seeds": len(vals),
                         "profile": rec["profile"], "source": "ours", "ci_low": iv.low if iv else math.nan,
                         "ci_high": iv.high if iv else math.nan, "n_total": s.n_total, "last_k": s.window})
    return rows


# ---------------------------------------------------------------- rendering
TABLE2_ABS_TOL, TABLE2_REL_TOL = 10.0, 0.25   # Table 2's agreement mark: |ours - paper| > max(10, 25% of |paper|)


def write_table2(records: list[dict], out_dir: Path, profile: str, k: int | None = None) -> dict:
    """``table2.csv`` (long: ours + the paper's) and ``table2.md`` / ``.tex``: one row per (task, method), per metric
    ours (mean [95% bootstrap CI] over the non-degenerate seeds, n shown) | paper | ✗ beyond the tolerance, footnotes
    from ``paper/reference/notes.csv``.
    Refuses to write anything without records (so a committed table is never blanked)."""
    import pandas as pd

    from bench.render.glance import differs_by, glance_frame, latex, markdown, read_notes
    from bench.render.outputs import markdown_stamp, tex_stamp

    if not records:
        raise ValueError(f"table2: no finished records for profile {profile!r}; nothing written to {out_dir}/")
    from bench.measure.seed_scores import LAST_K, degenerate_seeds, reference_of
    from bench.runs.reference_policies import load

    order = methods_of(records)
    labels = {m: label_of(DEEP_METHODS, m) for m in order}
    ours = pd.DataFrame(table_rows(records, k))
    ref = pd.read_csv(Path(__file__).resolve().parents[2] / "paper" / "reference" / "table2.csv", comment="#")
    cols = ["task", "method", "metric", "value", "std", "n_seeds", "profile", "source"]
    extra = ["ci_low", "ci_high", "n_total", "last_k"]
    both = pd.concat([ours[cols + extra] if len(ours) else pd.DataFrame(columns=cols + extra), ref[cols]],
                     ignore_index=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out_dir / "table2.csv", "md": out_dir / "table2.md", "tex": out_dir / "table2.tex"}
    atomic_write_text(paths["csv"], both.to_csv(index=False, float_format="%.6g"))
    shown = both.copy()      # ours: the interval and n in the std slot, for the cell (the paper's: its std)
    shown["std"] = [(r.ci_low, r.ci_high, r.n_seeds, r.n_total) if r.source == "ours" else r.std
                    for r in both.itertuples()]

    def fmt(metric, v, sd):
        if isinstance(sd, tuple):
            lo, hi, n, total = sd
            if not n:
                return f"fails (degenerate), n = 0 of {total:g}"
            cell = f"{float(v):.1f} [{float(lo):.1f}, {float(hi):.1f}]"
            if n <= total / 2:
                return f"fails (degenerate): {cell} (n = {n:g} of {total:g})"
            return cell + (f" (n = {n:g} of {total:g})" if n < total else "")
        if v is None or math.isnan(float(v)):
            return ""
        return f"{float(v):.1f} ± {float(sd):.1f}" if not math.isnan(float(sd)) else f"{float(v):.1f}"

    tasks = [t for t in TASKS if t in set(both.task)]
    asked = {(r["task"], r["method"]) for r in records}     # the rows asked for (--tasks, --methods), not all 32
    keys = [(t, m) for t in tasks for m in order if (t, m) in asked]
    names = {"reward": "reward", "cost": "cost", "feasible_reward": "feasible reward",
             "violation_rate": "violation rate"}
    wide, footnotes = glance_frame(shown, keys, ["task", "method"], ["task", "method"], names, fmt,
                                   differs_by(TABLE2_ABS_TOL, TABLE2_REL_TOL), labels, read_notes("table2"),
                                   paper_metrics=("reward", "cost"))
    refs = load(profile)
    n_seeds = "/".join(str(n) for n in sorted({len(r["seeds"]) for r in records if "seeds" in r})) or "?"
    degenerate = {(r["task"], labels[r["method"]]): bad for r in records
                  if (bad := degenerate_seeds(r, reference_of(refs.get(r["task"])), k or LAST_K))}
    for task, label in degenerate:      # shown, marked, and listed: never a silent result
        hit = (wide["task"] == task) & (wide["method"] == label)
        wide.loc[hit, "method"] = f"{label} ⚠"
    degenerate_note = "".join(
        f"⚠ degenerate ({task}, {label}): " + "; ".join(
            f"seed {d['seed']}" + (f" (reward {d['reward']:.1f})" if "reward" in d else "") + f": {d['why']}"
            for d in seeds) + "\n"
        for (task, label), seeds in degenerate.items())
    md = (f"# Table 2: MuJoCo testing performance (profile `{profile}`)\n\n" + markdown_stamp() +
          f"Ours: mean [95% bootstrap interval] over seeds of each seed's mean over its last {k or LAST_K} evaluations "
          f"(deterministic actor), {n_seeds} seeds;\n(n = m of {n_seeds}): degenerate seeds left out (⚠, listed "
          "below; `bench.cont_scores`); fails (degenerate): more than half of them. The paper's: mean ± std (its "
          "caption says 10 runs).\nreward / cost: cumulative per episode;\n"
          "feasible reward: reward until the first violation; violation rate: share of episodes that violate.\n"
          "paper: the published numbers (`paper/reference/table2.csv`, 1M steps); ours: this profile's budget.\n"
          f"✗: ours and the paper's differ by more than max({TABLE2_ABS_TOL:g}, {100 * TABLE2_REL_TOL:.0f}% of "
          "|paper|).\n" + degenerate_note + "\n" + markdown(wide, footnotes))
    atomic_write_text(paths["md"], md)
    caption = (f"Table 2 (MuJoCo, profile {profile}). Ours: mean [95\\% bootstrap interval] over {n_seeds} seeds of "
               f"each seed's mean over its last {k or LAST_K} evaluations, degenerate seeds left out "
               f"(n = m of {n_seeds}); the paper's: mean ± std (its caption says 10 runs)")
    atomic_write_text(paths["tex"], tex_stamp() + latex(wide, footnotes, caption, "tab:table2"))
    return {k: str(v) for k, v in paths.items()}


LAST_QUARTER = 0.75   # the flatness window: evaluations at or after 3/4 of the run's final step


def flatness(records: list[dict]) -> list[dict]:
    """Per (task, method, metric in reward / cost): is the learning curve flat over the last quarter of training?

    ``change`` = the least-squares slope of the seed-mean curve over the evaluations in the last quarter times
    that window's length (the drift the curve shows there); ``seed_sd`` = the seeds' standard deviation,
    averaged over the same evaluations. ``flat``: |change| <= seed_sd (a curve that still moves by more than
    the seeds disagree is not flat; a window of fewer than 3 evaluations is not judged, ``flat`` None)."""
    rows = []
    for rec in records:
        hist = rec.get("history") or []
        if not hist:
            continue
        steps = np.array([h["step"] for h in hist], dtype=float)
        window = steps >= LAST_QUARTER * steps[-1]
        for metric in ("reward", "cost"):
            vals = np.array([[p[metric] for p in h["eval"]["per_seed"]] for h in hist], dtype=float)[window]
            x, mean = steps[window], vals.mean(1)
            n = len(x)
            change = float(np.polyfit(x, mean, 1)[0] * (x[-1] - x[0])) if n >= 2 else math.nan
            sd = float(vals.std(1, ddof=1).mean()) if vals.shape[1] > 1 else math.nan
            flat = None if n < 3 or math.isnan(sd) else bool(abs(change) <= sd)
            rows.append({"task": rec["task"], "method": rec["method"], "metric": metric, "profile": rec["profile"],
                         "window_start": int(x[0]), "window_end": int(x[-1]), "evaluations": n,
                         "start_mean": float(mean[0]), "end_mean": float(mean[-1]), "change": change,
                         "seed_sd": sd, "flat": flat})
    return rows


def write_flatness(records: list[dict], out_dir: Path, profile: str) -> list[str]:
    """``flatness.csv`` and ``flatness.md``: the evidence for a profile's training length (``flatness``)."""
    import pandas as pd

    from bench.render.outputs import markdown_stamp

    rows = flatness(records)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out_dir / "flatness.csv", out_dir / "flatness.md"
    frame = pd.DataFrame(rows)
    atomic_write_text(csv_path, frame.to_csv(index=False, float_format="%.6g"))
    judged = [r for r in rows if r["flat"] is not None]
    n_flat = sum(r["flat"] for r in judged)
    labels = {m: label_of(DEEP_METHODS, m) for m in methods_of(records)}
    not_flat = [f"{r['task']} / {labels.get(r['method'], r['method'])} {r['metric']}" for r in judged if not r["flat"]]
    lines = [f"# Are the learning curves flat over the last quarter? (profile `{profile}`)\n", markdown_stamp(),
             f"Per run: the seed-mean curve's least-squares drift over the evaluations at or after "
             f"{LAST_QUARTER:g} of training (`change`), against the seeds' standard deviation there (ddof = 1, "
             "averaged over those evaluations: `seed sd`). "
             "Flat: |change| <= seed sd.\n",
             (f"**{n_flat} of {len(judged)} curves flat**" + (f"; not flat: {', '.join(not_flat)}" if not_flat else "")
              + ".\n") if judged else "**Not judged**: fewer than 3 evaluations in each last quarter.\n",
             "| task | method | metric | window | start | end | change | seed sd | flat |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        verdict = "-" if r["flat"] is None else ("yes" if r["flat"] else "**no**")
        lines.append(f"| {r['task']} | {labels.get(r['method'], r['method'])} | {r['metric']} | "
                     f"{r['window_start']}-{r['window_end']} ({r['evaluations']}) | {r['start_mean']:.1f} | "
                     f"{r['end_mean']:.1f} | {r['change']:+.1f} | {r['seed_sd']:.1f} | {verdict} |")
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    return [str(csv_path), str(md_path)]
