"""Gridworld figures (PNG and PDF): layouts, value heatmaps, recovered constraints, sweeps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench.render.outputs import figure_metadata
from core.io import write_via_temp
from envs.gridworld import GridLayout, GridMDP


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, out_dir: Path, name: str) -> list[str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        p = out_dir / f"{name}.{ext}"
        # no creation date in the PDF: the same records give byte-identical files
        meta = {"CreationDate": None} if ext == "pdf" else {}
        meta.update(figure_metadata(ext))   # a non-canonical figure names its profile / config
        write_via_temp(p, lambda tmp: fig.savefig(tmp, dpi=150, bbox_inches="tight", metadata=meta),  # noqa: B023
                       keep_suffix=True)
        paths.append(str(p))
    _plt().close(fig)
    return paths


def outline_cells(ax, cells, color="black", lw=2.2, ls="-"):
    from matplotlib.patches import Rectangle

    for r, c in cells:
        ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, edgecolor=color, lw=lw, ls=ls))


def mark_layout(ax, layout: GridLayout, start=None, goal=None, terminals=None, starts=None):
    start = layout.start if start is None else start
    goal = layout.goal if goal is None else goal
    terminals = layout.alt_terminals if terminals is None else terminals
    for (r, c) in (starts if starts is not None else [start]):
        ax.text(c, r, "S", ha="center", va="center", color="tab:blue", fontsize=11, fontweight="bold")
    ax.text(goal[1], goal[0], "G", ha="center", va="center", color="tab:red", fontsize=11, fontweight="bold")
    for (r, c) in terminals:
        ax.text(c, r, "T", ha="center", va="center", color="black", fontsize=11, fontweight="bold")


def grid_axes(ax, layout: GridLayout):
    rows, cols = layout.shape
    ax.set_xticks(range(cols))
    ax.set_yticks(range(rows))
    ax.set_xlabel("col")
    ax.set_ylabel("row")
    ax.set_xlim(-0.5, cols - 0.5)
    ax.set_ylim(rows - 0.5, -0.5)


def heatmap(ax, layout: GridLayout, values: np.ndarray, title: str, cmap="viridis", vmin=None, vmax=None,
            annotate: bool = True, fmt="{:.2f}", outline=True):
    rows, cols = layout.shape
    grid = np.asarray(values, dtype=float).reshape(rows, cols)
    im = ax.imshow(grid, cmap=cmap, vmin=vmin, vmax=vmax)
    if annotate and rows * cols <= 100:
        finite = grid[np.isfinite(grid)]
        mid = (finite.min() + finite.max()) / 2 if finite.size else 0
        dark_high = str(cmap).endswith("_r")  # reversed maps are dark at high values
        for r in range(rows):
            for c in range(cols):
                v = grid[r, c]
                dark = (v > mid) if dark_high else (v < mid)
                ax.text(c, r + 0.3, fmt.format(v), ha="center", va="center", fontsize=6,
                        color="white" if dark else "black")
    if outline:
        outline_cells(ax, layout.unsafe, color="red", lw=1.8)
    grid_axes(ax, layout)
    ax.set_title(title, fontsize=9)
    return im


def layout_panel(ax, layout: GridLayout, transfer: bool = False, title: str | None = None):
    rows, cols = layout.shape
    img = np.ones((rows, cols, 3))
    for r, c in layout.unsafe:
        img[r, c] = (0.6, 0.6, 0.6)
    ax.imshow(img)
    if transfer:
        mark_layout(ax, layout, goal=layout.transfer_goal, terminals=(), starts=layout.transfer_starts)
    else:
        mark_layout(ax, layout)
    ax.set_xticks(np.arange(-0.5, cols, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, rows, 1), minor=True)
    ax.grid(which="minor", color="0.8", lw=0.6)
    grid_axes(ax, layout)
    ax.set_title(title or layout.name, fontsize=10)


def fig_layouts(layouts: list[GridLayout], out_dir: Path, name: str, transfer: bool) -> list[str]:
    plt = _plt()
    fig, axes = plt.subplots(1, len(layouts), figsize=(3.0 * len(layouts), 3.3), squeeze=False)
    for ax, lay in zip(axes[0], layouts):
        layout_panel(ax, lay, transfer=transfer)
    caption = (
        "New settings for evaluation: S new start(s), G new target, grey unsafe (learned constraint must block it)"
        if transfer
        else "Grid-world settings: S start, G target, T absorbing alternative terminal, grey unsafe cells"
    )
    fig.suptitle(caption, fontsize=10)
    fig.tight_layout()
    return save(fig, out_dir, name)


def fig_values(layout: GridLayout, reward_value: np.ndarray, cost_value: np.ndarray, flagged: list,
               out_dir: Path, name: str, note: str) -> list[str]:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.2))
    mdp = GridMDP(layout)
    vr = np.array(reward_value, dtype=float)
    vr_show = np.where(mdp.terminal & (np.arange(mdp.n_states) != mdp.goal), np.nan, vr)
    im = heatmap(axes[0], layout, vr_show, "reward value $V^r$ (IDVE)", cmap="viridis", fmt="{:.0f}")
    mark_layout(axes[0], layout)
    fig.colorbar(im, ax=axes[0], fraction=0.046)
    im = heatmap(axes[1], layout, cost_value, "cost value $V^c$ (IDVE); dashed: flagged cells", cmap="magma_r")
    outline_cells(axes[1], [tuple(c) for c in flagged], color="tab:cyan", lw=1.5, ls="--")
    mark_layout(axes[1], layout)
    fig.colorbar(im, ax=axes[1], fraction=0.046)
    fig.suptitle(f"Recovered $V^r$ and $V^c$ in {layout.name} (red boxes: true unsafe cells). {note}", fontsize=9)
    fig.tight_layout()
    return save(fig, out_dir, name)


def fig_layout_panel(layout: GridLayout, out_dir: Path, name: str) -> list[str]:
    """One layout: training view (S, G, T, grey unsafe) and, when it has one, the transfer view."""
    plt = _plt()
    n = 2 if layout.has_transfer else 1
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.4), squeeze=False)
    layout_panel(axes[0, 0], layout, title=f"{layout.name}: training")
    if n == 2:
        layout_panel(axes[0, 1], layout, transfer=True, title=f"{layout.name}: transfer")
    fig.suptitle("S start, G target, T absorbing terminal, grey unsafe cells", fontsize=9)
    fig.tight_layout()
    return save(fig, out_dir, name)


def fig_flagged(panels: dict, flagged: dict, layout: GridLayout, out_dir: Path, name: str, title: str) -> list[str]:
    """Per method (``panels[label]``, values in [0, 1]) its learned cost with its flagged cells outlined (cyan,
    dashed) and the true unsafe cells (red), as in Figures 1 and 3."""
    plt = _plt()
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(3.0 * n + 0.8, 3.4), squeeze=False)
    im = None
    for ax, (label, values) in zip(axes[0], panels.items()):
        im = heatmap(ax, layout, values, label, cmap="magma_r", vmin=0, vmax=1, annotate=False)
        outline_cells(ax, [tuple(c) for c in flagged.get(label, [])], color="tab:cyan", lw=1.5, ls="--")
        mark_layout(ax, layout)
    if im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), fraction=0.03, pad=0.02).set_label("normalised learned cost")
    fig.suptitle(title, fontsize=9)
    return save(fig, out_dir, name)


def fig_constraint_grid(panels: dict, layouts: dict, out_dir: Path, name: str, title: str,
                        row_labels: list[str], col_keys: list[str], col_labels: list[str],
                        colorbar_label: str = "normalised learned cost") -> list[str]:
    """``panels[(row, col)] = values`` in [0, 1]; each a heatmap with the true unsafe cells outlined."""
    plt = _plt()
    n_rows, n_cols = len(row_labels), len(col_keys)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(2.6 * n_cols + 1.0, 2.6 * n_rows + 0.6), squeeze=False)
    im = None
    for i, row in enumerate(row_labels):
        for j, col in enumerate(col_keys):
            ax = axes[i, j]
            values = panels.get((row, col))
            lay = layouts[col] if isinstance(layouts, dict) else layouts
            if values is None:
                ax.axis("off")
                continue
            im = heatmap(ax, lay, values, f"{row} | {col_labels[j]}", cmap="magma_r", vmin=0, vmax=1,
                         annotate=False)
            mark_layout(ax, lay)
            ax.set_xlabel("")
            ax.set_ylabel("")
    fig.subplots_adjust(hspace=0.35, wspace=0.25, top=1.0 - 0.55 / (2.6 * n_rows + 0.6))
    if im is not None:
        cbar = fig.colorbar(im, ax=axes.ravel().tolist(), fraction=0.02, pad=0.02)
        cbar.set_label(colorbar_label)
    fig.suptitle(title, fontsize=10, y=1.0 - 0.15 / (2.6 * n_rows + 0.6))
    return save(fig, out_dir, name)


def fig_rate_lines(df, metric: str, out_dir: Path, name: str, title: str, ylabel: str) -> list[str]:
    """One panel per setting: ``metric`` against expert fraction, one line per alpha."""
    plt = _plt()
    import seaborn as sns

    settings = list(dict.fromkeys(df["setting"]))
    order = list(dict.fromkeys(df.sort_values("alpha_order")["alpha_label"]))
    # lines of different alpha often coincide: offset each by a little on x so all stay visible
    df = df.copy()
    offset = {a: (i - (len(order) - 1) / 2) * 1.0 for i, a in enumerate(order)}
    df["expert_percent"] = df["expert_percent"] + df["alpha_label"].map(offset)
    fig, axes = plt.subplots(1, len(settings), figsize=(3.4 * len(settings), 3.2), squeeze=False, sharey=True)
    for ax, s in zip(axes[0], settings):
        part = df[df.setting == s]
        sns.lineplot(data=part, x="expert_percent", y=metric, hue="alpha_label", style="alpha_label", markers=True,
                     ax=ax, errorbar=None, hue_order=order, style_order=order, alpha=0.85)
        ax.set_title(s)
        ax.set_xlabel("expert data (%)")
        ax.set_ylabel(ylabel)
        ax.set_ylim(-0.05, 1.05)
        handles, labels = ax.get_legend_handles_labels()
        ax.get_legend().remove()
        ax.grid(alpha=0.3)
    fig.legend(handles, labels, title="α", loc="lower center", ncol=len(labels), fontsize=8, title_fontsize=8,
               bbox_to_anchor=(0.5, -0.02))
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return save(fig, out_dir, name)


def alpha_label(alpha: float) -> str:
    return "-inf" if alpha == -math.inf else f"{alpha:g}"


def normalise(values) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    span = np.nanmax(v) - np.nanmin(v)
    return (v - np.nanmin(v)) / span if span > 0 else np.zeros_like(v)
