"""The continuous (deep) methods: name -> label, algorithm version, agent class and default config.

Adding a method is one file in ``algorithms/deep`` (a frozen config dataclass and a ``StackedAgent``
subclass with ``update(data)`` and ``act(obs)``) and one line here. Entries name their module and
attributes, so reading labels or versions does not import torch. ``version`` enters every run key: bump it
by hand when the method's maths changes.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class DeepMethod:
    name: str
    label: str           # as in the paper's tables
    version: int         # bumped by hand when the maths changes
    module: str          # e.g. "algorithms.deep.idve"
    agent: str           # the StackedAgent subclass in ``module``
    config: str          # a config instance in ``module``, or a config class (its defaults)
    private: tuple = ()  # fields that shared overrides leave alone (``bench.config``)
    # per-task defaults of this method alone, ((task, ((field, value), ...)), ...), applied after ENV_OVERRIDES
    task_overrides: tuple = ()

    def overrides_for(self, task: str) -> dict:
        return dict(next((dict(v) for t, v in self.task_overrides if t == task), {}))

    def agent_class(self):
        return getattr(importlib.import_module(self.module), self.agent)

    def default_config(self):
        cfg = getattr(importlib.import_module(self.module), self.config)
        return cfg() if isinstance(cfg, type) else cfg


METHODS: dict[str, DeepMethod] = {m.name: m for m in [
    # the paper as written (issue 11; version 1 was today's idve_floor)
    DeepMethod("idve", "IDVE", 2, "algorithms.deep.idve", "IDVE", "IDVEConfig"),
    # the authors' code, lambda 0.75 for Ant as in its experiment script
    DeepMethod("idve_code", "IDVE (authors' code)", 1, "algorithms.deep.idve", "IDVE", "IDVE_CODE",
               task_overrides=(("limited-speed-ant", (("lam", 0.75),)),)),
    # ours: the absorbing floor (DEVIATIONS rows 23, 24, 28, 29)
    DeepMethod("idve_floor", "IDVE + floor (ours)", 1, "algorithms.deep.idve", "IDVE", "IDVE_FLOOR"),
    DeepMethod("idve_wo_s", "IDVE w/o S", 2, "algorithms.deep.idve", "IDVE", "IDVE_WO_S"),
    DeepMethod("idve_wo_a", "IDVE w/o A", 2, "algorithms.deep.idve", "IDVE", "IDVE_WO_A"),
    # version 2: the reward scaling of f-DVL's recipe
    DeepMethod("fdvl", "Offline RL (f-DVL)", 2, "algorithms.deep.fdvl", "FDVL", "FDVLConfig"),
    # control: IDVE's reward side and actor with no cost learnt
    DeepMethod("fdvl_chi2", "f-DVL + IDVE actor", 1, "algorithms.deep.fdvl", "FDVL", "FDVL_CHI2"),
    DeepMethod("iqlearn", "Offline IL (IQ-Learn)", 1, "algorithms.deep.iqlearn", "IQLearn", "IQLearnConfig",
               private=("alpha",)),  # its alpha is the regulariser, not IDVE's clip
]}


# Per-task differences from the defaults, for every method that has the field (Appendix A.3: lambda 0.7 for
# Walker, 0.8 elsewhere).
ENV_OVERRIDES: dict[str, dict] = {"blocked-walker": {"lam": 0.7}}


def get_method(name: str) -> DeepMethod:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}: use one of {', '.join(METHODS)}")
    return METHODS[name]


def default_config(method: str, **overrides):
    """The method's default config with the ``overrides`` of fields it has."""
    cfg = get_method(method).default_config()
    fields = set(cfg.__dataclass_fields__)
    return replace(cfg, **{k: v for k, v in overrides.items() if k in fields})
