"""Tables that read at a glance: one row per (setting, expert fraction, method) or (task, method); per metric
three columns: ours (mean ± std over seeds) | paper | a mark where they differ by more than a stated tolerance;
footnotes for the paper's known errors (``paper/reference/notes.csv``). Used by Tables 1, 6 (``bench.render.tables``)
and 2 (``bench.runs.continuous``); the CSVs stay in long format.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd


NOTES = Path(__file__).resolve().parents[2] / "paper" / "reference" / "notes.csv"
MARK = "✗"
FOOTMARKS = ("†", "‡", "§", "¶")


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def read_notes(table: str) -> dict:
    """``(setting or task, method, metric) -> note`` for one table, from ``paper/reference/notes.csv``."""
    import pandas as pd
    if not NOTES.exists():
        return {}
    df = pd.read_csv(NOTES, comment="#")
    df = df[df.table == table]
    return {(r.setting, r.method, r.metric): r.note for r in df.itertuples()}


def glance_frame(both: pd.DataFrame, keys: list[tuple], key_cols: list[str], key_labels: list[str],
                 metric_names: dict, fmt: Callable, differs: Callable, method_labels: dict,
                 notes: dict | None = None, paper_metrics=None) -> tuple[pd.DataFrame, list[str]]:
    """The wide frame and its footnotes. ``both``: long rows (``key_cols``, metric, value, std, source);
    ``keys``: the row keys in order; ``fmt(metric, value, std)`` a cell; ``differs(metric, ours, paper)`` the mark;
    ``notes[(setting, method, metric)]`` a known error of a paper number (footnoted)."""
    import pandas as pd
    look = {}
    for row in both.itertuples(index=False):
        d = row._asdict()
        look[(tuple(d[c] for c in key_cols), d["metric"], d["source"])] = (d["value"], d["std"])
    notes = notes or {}
    foot: dict[str, str] = {}
    rows = []
    for key in keys:
        row = {}
        for col, label in zip(key_cols, key_labels):
            v = key[key_cols.index(col)]
            row[label] = (method_labels.get(v, v) if col == "method" else
                          f"{100 * v:.0f}%" if col == "expert_fraction" else v)
        for metric, name in metric_names.items():
            ours, paper = look.get((key, metric, "ours")), look.get((key, metric, "paper"))
            row[f"{name} ours"] = fmt(metric, *ours) if ours else ""
            if paper_metrics is not None and metric not in paper_metrics:
                continue
            text = fmt(metric, *paper) if paper else ""
            note = notes.get((key[key_cols.index("setting")] if "setting" in key_cols else key[0],
                              key[key_cols.index("method")], metric))
            if note and text:
                mark = foot.setdefault(note, FOOTMARKS[len(foot) % len(FOOTMARKS)])
                text += f" {mark}"
            row[f"{name} paper"] = text
            row[f"{name} {MARK}"] = MARK if ours and paper and differs(metric, ours[0], paper[0]) else ""
        rows.append(row)
    footnotes = [f"{mark} {note}" for note, mark in foot.items()]
    return pd.DataFrame(rows), footnotes


def markdown(frame: pd.DataFrame, footnotes: list[str]) -> str:
    text = frame.to_markdown(index=False, disable_numparse=True) + "\n"
    if footnotes:
        text += "\n" + "\n".join(f"{f}  " for f in footnotes) + "\n"
    return text


def latex(frame: pd.DataFrame, footnotes: list[str], caption: str, label: str) -> str:
    tex = frame.to_latex(index=False, escape=True, caption=caption, label=label)
    for char, cmd in (("±", "$\\pm$"), (MARK, "$\\times$"), ("†", "$\\dagger$"), ("‡", "$\\ddagger$"),
                      ("§", "\\S{}"), ("¶", "\\P{}")):
        tex = tex.replace(char, cmd)
    for f in footnotes:
        tex += "% " + f.replace("±", "+-") + "\n"
    return tex


def differs_by(abs_tol: float, rel_tol: float = 0.0) -> Callable:
    """A ``differs`` for ``glance_frame``: |ours - paper| > max(abs_tol, rel_tol * |paper|); -inf equals only -inf."""
    def differs(metric, ours, paper) -> bool:
        if _missing(ours) or _missing(paper):
            return False
        if math.isinf(ours) or math.isinf(paper):
            return ours != paper
        return abs(ours - paper) > max(abs_tol, rel_tol * abs(paper)) + 1e-9
    return differs
