"""The gridworld (tabular) methods: name -> label, algorithm version, default config, solver.

Adding a method is one file in ``algorithms/tabular`` (a frozen config dataclass with ``to_dict`` and a
``train(config, dataset) -> TabularResult``) and one line here; a method whose runs can be solved as one
stacked problem gives ``stack_key`` and ``train_stacked`` too (``bench.gridworld.stacks``). ``version`` enters
every run key: bump it by hand when the method's maths changes, so its old records are not reused (a refactor that
changes no maths keeps them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from algorithms.tabular import fdvl, idve, iqlearn


@dataclass(frozen=True)
class TabularMethod:
    name: str
    label: str           # as in the paper's tables
    version: int         # bumped by hand when the maths changes
    config: object       # frozen dataclass with the defaults
    train: Callable
    private: tuple = ()  # fields that shared overrides leave alone (``bench.config``)
    # runs whose configs give the same stack_key (not None), on one layout, may be trained together:
    # train_stacked(configs, datasets) -> [TabularResult], the same numbers as train one by one
    stack_key: Callable | None = None
    train_stacked: Callable | None = None


STACKED = {"stack_key": idve.schedule, "train_stacked": idve.train_stacked}   # gap: schedule() is None

METHODS: dict[str, TabularMethod] = {m.name: m for m in [
    # idve: the paper as written; idve_code: the authors' gridworld code; idve_gap: our expert-gap rule
    # (paper/DEVIATIONS.md); the ablations are of idve (the paper's objective). The Adam-based four went up one
    # version with the compiled Adam loops (algorithms/tabular/adam_jit.py): the same maths, other rounding
    TabularMethod("idve", "IDVE", 3, idve.IDVEConfig(), idve.train, private=("objective",), **STACKED),
    TabularMethod("idve_code", "IDVE (authors' code)", 2, idve.IDVE_CODE, idve.train,
                  private=("objective", "initial"), **STACKED),
    TabularMethod("idve_gap", "IDVE (gap rule)", 1, idve.IDVE_GAP, idve.train, private=("objective",), **STACKED),
    TabularMethod("idve_wo_s", "IDVE w/o S", 3, idve.IDVE_WO_S, idve.train,
                  private=("objective", "alpha"), **STACKED),  # w/o S is alpha=-inf
    TabularMethod("idve_wo_a", "IDVE w/o A", 3, idve.IDVE_WO_A, idve.train, private=("objective",), **STACKED),
    TabularMethod("fdvl", "Offline RL (f-DVL)", 1, fdvl.FDVLConfig(), fdvl.train),
    TabularMethod("iqlearn", "Offline IL (IQ-Learn)", 1, iqlearn.IQLearnConfig(), iqlearn.train,
                  private=("alpha",)),  # its alpha is the regulariser, not IDVE's clip
]}


def get_method(name: str) -> TabularMethod:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}: use one of {', '.join(METHODS)}")
    return METHODS[name]
