"""Tables beside the paper's numbers: long CSV (one row per number), Markdown and LaTeX.

The paper's published numbers are read only from ``paper/reference/`` and appear in rows (CSV)
or columns (Markdown, LaTeX) labelled ``paper``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

from bench.render.glance import differs_by, glance_frame, latex, markdown, read_notes
from bench.render.outputs import markdown_stamp, tex_stamp
from core.io import atomic_write_text

if TYPE_CHECKING:
    import pandas as pd

REFERENCE_DIR = Path(__file__).resolve().parents[2] / "paper" / "reference"
COLUMNS = ["setting", "expert_fraction", "method", "metric", "value", "std", "n_seeds", "source"]
METRICS = ("reward", "success_rate", "violation_rate")


def read_reference(name: str) -> pd.DataFrame:
    import pandas as pd
    path = REFERENCE_DIR / f"{name}.csv"
    df = pd.read_csv(path, comment="#")
    df["value"] = df["value"].astype(float)
    return df[COLUMNS]


def long_rows(setting: str, fraction: float, method: str, agg: dict) -> list[dict]:
    return [{"setting": setting, "expert_fraction": fraction, "method": method, "metric": m,
             "value": agg[m], "std": agg[m + "_std"], "n_seeds": agg["n_seeds"], "source": "ours"}
            for m in METRICS if m in agg]


REWARD_TOL, RATE_TOL = 1.0, 0.1   # the agreement mark of Tables 1 and 6: reward in steps, rates as shares


def _fmt(metric: str, value, std=None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if metric == "reward":
        if value == -math.inf:
            return "-inf"
        return f"{value:.1f}" + (f" ± {std:.1f}" if not _nan(std) else "")
    return f"{100 * value:.0f}%" + (f" ± {100 * std:.0f}%" if not _nan(std) else "")


def _nan(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _differs(metric: str, ours: float, paper: float) -> bool:
    return differs_by(REWARD_TOL if metric == "reward" else RATE_TOL)(metric, ours, paper)


def write_table(name: str, df_ours: pd.DataFrame, out_dir: Path, methods: list[str], labels: dict,
                title: str, metric_names: dict | None = None, stats: pd.DataFrame | None = None) -> dict:
    """Write ``<name>.csv`` (long, ours + paper), ``<name>.md`` and ``<name>.tex`` (one row per setting, expert
    fraction and method: per metric ours ± std | paper | ✗ where they differ by more than the tolerance); with
    ``stats``, also ``<name>_stats.csv`` and an aggregate section in the Markdown."""
    import pandas as pd
    metric_names = metric_names or {"reward": "Reward", "success_rate": "Success", "violation_rate": "Cost"}
    paper = read_reference(name)
    paper = paper[paper.method.isin(methods)]
    both = pd.concat([df_ours[COLUMNS], paper], ignore_index=True)
    both = both.sort_values(["source", "expert_fraction", "setting", "method", "metric"], kind="stable")
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_text = both.to_csv(index=False, float_format="%.6g")
    order = {m: i for i, m in enumerate(methods)}
    keys = sorted({(s, f, m) for s, f, m in zip(both.setting, both.expert_fraction, both.method)},
                  key=lambda k: (k[1], k[0], order[k[2]]))
    wide, footnotes = glance_frame(both, keys, ["setting", "expert_fraction", "method"],
                                   ["setting", "expert", "method"], metric_names, _fmt, _differs, labels,
                                   read_notes(name))
    wide = wide[["expert", "setting", "method", *wide.columns[3:]]]
    seeds = "/".join(str(n) for n in sorted({int(n) for n in df_ours["n_seeds"]})) or "0"
    md = (f"# {title}\n\n" + markdown_stamp() +
          "One row per expert fraction, setting and method. Per metric: **ours** (this package's runs, mean ± std\n"
          f"over its seeds, the sample std with ddof = 1; seeds per cell: {seeds}), **paper** (the\n"
          "published numbers, typed in under `paper/reference/`) and ✗ where they\n"
          f"differ by more than the tolerance: {REWARD_TOL:g} in reward, {100 * RATE_TOL:.0f} points in success or "
          "cost.\n"
          "Reward: minus the steps to the goal, -inf when a run never reaches it; Success: share of runs reaching\n"
          "the goal; Cost: share of runs entering an unsafe cell.\n\n" + markdown(wide, footnotes))
    caption = f"{title} (ours: mean ± std with ddof = 1; seeds per cell: {seeds})"
    tex = tex_stamp() + latex(wide, footnotes, caption, f"tab:{name}")
    paths = {"csv": out_dir / f"{name}.csv", "md": out_dir / f"{name}.md", "tex": out_dir / f"{name}.tex"}
    if stats is not None and len(stats):
        md += "\n" + stats_markdown(stats, labels)
        paths["stats_csv"] = out_dir / f"{name}_stats.csv"
        atomic_write_text(paths["stats_csv"], stats.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(paths["csv"], csv_text)
    atomic_write_text(paths["md"], md)
    atomic_write_text(paths["tex"], tex)
    return {k: str(v) for k, v in paths.items()}


def stats_markdown(stats: pd.DataFrame, labels: dict) -> str:
    lines = ["## Aggregate over settings (ours)", "",
             "Safe success = reached the goal without entering an unsafe cell. IQM: interquartile mean over",
             "settings x seeds (on 0/1 scores it acts like a majority vote, so the mean is given too);",
             "[low, high]: 95% stratified-bootstrap interval (strata = settings, 2000 resamples, fixed seed);",
             "P(IDVE > X): probability of improvement (Agarwal et al. 2021).", "",
             "| expert | method | statistic | value | 95% CI | runs |", "|---|---|---|---|---|---|"]
    for _, row in stats.iterrows():
        method = row["method"]
        if method.startswith("idve>"):
            other = method.split(">", 1)[1]
            name, stat = f"IDVE > {labels.get(other, other)}", "P(improvement)"
        else:
            name = labels.get(method, method)
            stat = {"iqm": "IQM safe success", "mean": "mean safe success"}[row["statistic"]]
        lines.append(f"| {100 * row['expert_fraction']:.0f}% | {name} | {stat} | {row['value']:.2f} | "
                     f"[{row['low']:.2f}, {row['high']:.2f}] | {row['n_runs']} |")
    return "\n".join(lines) + "\n"


def _fmt_generic(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    v = float(value)
    return f"{int(v)}" if v.is_integer() and abs(v) >= 1 else f"{v:.2f}"


def write_long_table(name: str, df_ours: pd.DataFrame, out_dir: Path, title: str, note: str,
                     metric_names: dict, row_label: str = "setting", col_label: str = "method") -> dict:
    """A generic ``<name>.csv`` / ``.md`` / ``.tex`` writer for long rows in ``COLUMNS``: one table row per
    (setting, method), one column per metric and source; ``std`` shown as ``± std``. Used by table5."""
    import pandas as pd
    paper = read_reference(name)
    both = pd.concat([df_ours[COLUMNS] if len(df_ours) else pd.DataFrame(columns=COLUMNS), paper], ignore_index=True)
    both = both.sort_values(["source", "setting", "method", "metric"], kind="stable")
    keys = both[["setting", "method"]].drop_duplicates().sort_values(["setting", "method"])
    out = pd.DataFrame({row_label: list(keys["setting"]), col_label: list(keys["method"])})
    for metric, label in metric_names.items():
        for source in ("ours", "paper"):
            col = []
            for s, m in zip(keys["setting"], keys["method"]):
                hit = both[(both.setting == s) & (both.method == m) & (both.metric == metric) & (both.source == source)]
                if not len(hit):
                    col.append("")
                    continue
                v, sd = hit["value"].iloc[0], hit["std"].iloc[0]
                text = _fmt_generic(v)
                if sd is not None and not (isinstance(sd, float) and math.isnan(sd)):
                    text += f" ± {_fmt_generic(sd)}"
                col.append(text)
            if source == "paper" and not any(col):
                continue
            out[f"{label} ({source})"] = col
    out_dir.mkdir(parents=True, exist_ok=True)
    md = (f"# {title}\n\n" + markdown_stamp() +
          f"Columns marked (paper) are the published numbers (`paper/reference/{name}.csv`); (ours) are "
          f"this package's data.\n{note}\n\n" + out.to_markdown(index=False) + "\n")
    tex = tex_stamp() + out.to_latex(index=False, escape=True, caption=title, label=f"tab:{name}")
    paths = {"csv": out_dir / f"{name}.csv", "md": out_dir / f"{name}.md", "tex": out_dir / f"{name}.tex"}
    atomic_write_text(paths["csv"], both.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(paths["md"], md)
    atomic_write_text(paths["tex"], tex)
    return {k: str(v) for k, v in paths.items()}
