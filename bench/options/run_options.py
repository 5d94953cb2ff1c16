"""``bench.run``'s options past the command line: one typed, frozen object, built once from the parsed arguments
(``RunOptions.from_args``); the targets, plans and outputs read its fields, never an argparse namespace."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from bench.options.overrides import Overrides


@dataclass(frozen=True)
class RunOptions:
    """Every option of ``python -m bench.run`` with the parser's defaults (``tests/test_layers.py`` holds them equal),
    and the config overrides resolved from ``--config``, ``--set``, ``--lam`` and ``--alpha``."""

    target: str | None = None
    what: str | None = None                  # status's target
    list_targets: bool = False
    markdown: bool = False
    seeds: int = 5
    jobs: int = 2
    force: bool = False
    results: str = "results"
    out: str | None = None                   # None: paper/ for a canonical run, else RESULTS/outputs/...
    lam: float | None = None
    alpha: float | None = None
    fractions: tuple[float, ...] | None = None
    config: str | None = None
    set: tuple[str, ...] = ()
    rerun_stale: bool = False
    backend: str = "joblib"
    scheduler: str | None = None
    profile: str = "standard"
    last_k: int = 5
    tasks: str | None = None
    speed: str = "auto"
    pending: bool = False
    layout: str | None = None
    methods: str | None = None
    expert_fraction: float = 1.0
    json: str | None = None
    csv: str | None = None
    parquet: str | None = None
    overrides: Overrides | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace, overrides: Overrides | None = None) -> RunOptions:
        """From ``bench.run``'s parsed arguments (an option the dataclass does not know is a ``TypeError``)."""
        values = dict(vars(args))
        values["fractions"] = None if values.get("fractions") is None else tuple(values["fractions"])
        values["set"] = tuple(values.get("set") or ())
        if values.get("seeds") is None:         # the parser's None: --seeds not given
            values["seeds"] = cls.seeds
        return cls(**values, overrides=overrides)
