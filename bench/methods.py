"""The registry of gridworld methods: name -> label, default config and solver.

Adding a method is one file in ``algorithms/tabular`` and one entry here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

from algorithms.tabular import fdvl, idve, iqlearn


@dataclass(frozen=True)
class Method:
    name: str
    label: str           # as in the paper's tables
    config: object       # frozen dataclass with the defaults
    train: Callable


GRID_METHODS: dict[str, Method] = {
    "idve": Method("idve", "IDVE", idve.IDVEConfig(), idve.train),
    "idve_wo_s": Method("idve_wo_s", "IDVE w/o S", idve.IDVE_WO_S, idve.train),
    "idve_wo_a": Method("idve_wo_a", "IDVE w/o A", idve.IDVE_WO_A, idve.train),
    "fdvl": Method("fdvl", "Offline RL (f-DVL)", fdvl.FDVLConfig(), fdvl.train),
    "iqlearn": Method("iqlearn", "Offline IL (IQ-Learn)", iqlearn.IQLearnConfig(), iqlearn.train),
}


def get_method(name: str) -> Method:
    if name not in GRID_METHODS:
        raise ValueError(f"unknown method {name!r}: use one of {', '.join(GRID_METHODS)}")
    return GRID_METHODS[name]


def parse_methods(text: str) -> list[str]:
    names = [m.strip() for m in text.split(",") if m.strip()]
    if not names:
        raise ValueError(f"--methods {text!r}: give a comma-separated list of {', '.join(GRID_METHODS)}")
    for n in names:
        get_method(n)
    return names


def config_with(method: str, overrides: dict | None) -> object:
    """The method's default config with ``overrides`` applied (only fields it has; alpha is
    left alone for IDVE w/o S, whose ablation *is* alpha = -inf)."""
    cfg = get_method(method).config
    if not overrides:
        return cfg
    fields = set(cfg.__dataclass_fields__)
    keep = {k: v for k, v in overrides.items() if k in fields}
    if method == "idve_wo_s":
        keep.pop("alpha", None)
    if method == "iqlearn":
        keep.pop("alpha", None)  # IQ-Learn's alpha is its regulariser, not the sparsity clip
    return replace(cfg, **keep) if keep else cfg


def alpha_of(record: dict) -> float:
    """IDVE's sparsity alpha from a run record's config (stored as the string "-inf" for -inf)."""
    alpha = record["config"]["alpha"]
    return -math.inf if alpha == "-inf" else float(alpha)
