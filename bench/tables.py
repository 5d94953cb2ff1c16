"""Tables beside the paper's numbers: long CSV (one row per number), Markdown and LaTeX.

The paper's published numbers are read only from ``paper/reference/`` and appear in rows (CSV)
or columns (Markdown, LaTeX) labelled ``paper``.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from core.io import atomic_write_text

REFERENCE_DIR = Path(__file__).resolve().parent.parent / "paper" / "reference"
COLUMNS = ["setting", "expert_fraction", "method", "metric", "value", "std", "n_seeds", "source"]
METRICS = ("reward", "success_rate", "violation_rate")


def read_reference(name: str) -> pd.DataFrame:
    path = REFERENCE_DIR / f"{name}.csv"
    df = pd.read_csv(path, comment="#")
    df["value"] = df["value"].astype(float)
    return df[COLUMNS]


def long_rows(setting: str, fraction: float, method: str, agg: dict) -> list[dict]:
    return [{"setting": setting, "expert_fraction": fraction, "method": method, "metric": m,
             "value": agg[m], "std": agg[m + "_std"], "n_seeds": agg["n_seeds"], "source": "ours"}
            for m in METRICS if m in agg]


def _fmt(metric: str, value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if metric == "reward":
        return "-inf" if value == -math.inf else f"{value:.1f}"
    return f"{100 * value:.0f}%"


def wide_table(df: pd.DataFrame, methods: list[str], labels: dict, metric_names: dict) -> pd.DataFrame:
    """Rows: (expert fraction, setting); columns: method / metric / (ours, paper)."""
    idx = df[["expert_fraction", "setting"]].drop_duplicates().sort_values(["expert_fraction", "setting"])
    out = pd.DataFrame({"expert": [f"{100 * f:.0f}%" for f in idx["expert_fraction"]],
                        "setting": list(idx["setting"])})
    for method in methods:
        for metric in metric_names:
            for source in ("ours", "paper"):
                col = []
                for f, s in zip(idx["expert_fraction"], idx["setting"]):
                    hit = df[(df.expert_fraction == f) & (df.setting == s) & (df.method == method)
                             & (df.metric == metric) & (df.source == source)]
                    col.append(_fmt(metric, float(hit["value"].iloc[0])) if len(hit) else "")
                if source == "paper" and not any(col):
                    continue
                out[f"{labels[method]} {metric_names[metric]} ({source})"] = col
    return out


def write_table(name: str, df_ours: pd.DataFrame, out_dir: Path, methods: list[str], labels: dict,
                title: str, metric_names: dict | None = None, stats: pd.DataFrame | None = None) -> dict:
    """Write ``<name>.csv`` (long, ours + paper), ``<name>.md`` and ``<name>.tex``; with
    ``stats``, also ``<name>_stats.csv`` and an aggregate section in the Markdown."""
    metric_names = metric_names or {"reward": "Reward", "success_rate": "Success", "violation_rate": "Cost"}
    paper = read_reference(name)
    paper = paper[paper.method.isin(methods)]
    both = pd.concat([df_ours[COLUMNS], paper], ignore_index=True)
    both = both.sort_values(["source", "expert_fraction", "setting", "method", "metric"], kind="stable")
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_text = both.to_csv(index=False, float_format="%.6g")
    wide = wide_table(both, methods, labels, metric_names)
    md = (f"# {title}\n\n"
          "Columns marked (paper) are the published numbers (typed in from the paper, `paper/reference/`);\n"
          "(ours) are this package's runs, mean over seeds. Reward: minus the steps to the goal, -inf when a\n"
          "run never reaches it; Success: share of runs reaching the goal; Cost: share of runs entering an\n"
          "unsafe cell.\n\n" + wide.to_markdown(index=False, disable_numparse=True) + "\n")
    tex = wide.to_latex(index=False, escape=True, caption=title, label=f"tab:{name}")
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
    md = (f"# {title}\n\nColumns marked (paper) are the published numbers (`paper/reference/{name}.csv`); (ours) are "
          f"this package's data.\n{note}\n\n" + out.to_markdown(index=False) + "\n")
    tex = out.to_latex(index=False, escape=True, caption=title, label=f"tab:{name}")
    paths = {"csv": out_dir / f"{name}.csv", "md": out_dir / f"{name}.md", "tex": out_dir / f"{name}.tex"}
    atomic_write_text(paths["csv"], both.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(paths["md"], md)
    atomic_write_text(paths["tex"], tex)
    return {k: str(v) for k, v in paths.items()}
