"""The gridworld (tabular) methods: one passport (``algorithms.passport.Method``) per method.

Adding a method is one file in ``algorithms/tabular`` (a frozen config dataclass with ``to_dict`` and a
``train(config, dataset) -> TabularResult``) and one line here, or the same passport in a module of your own
(``--methods MODULE:ATTR``, ``docs/extending.md``). ``version`` enters every run key: bump it by hand when the
method's maths changes, so its old records are not reused (a refactor that changes no maths keeps them). Its
``tags`` place it in Table 1, Table 6 and Figures 3, 4, 8 (the paper's row order). A method whose runs can be
solved as one stacked problem names ``stack_key`` and ``train_stacked`` too (``bench.runs.gridworld.stacks``).
"""

from __future__ import annotations

from algorithms.passport import Method, find


def _tabular(name, label, version, module, config, tags, private=(), stacked=False):
    """``stacked``: its runs of one schedule are solved as one problem (``idve.schedule``, ``idve.train_stacked``;
    the gap rule's schedule is None: it is not Adam-solved)."""
    extra = {"stack_key": "schedule", "train_stacked": "train_stacked"} if stacked else {}
    return Method(name, label, version, "tabular", module, "train", config, tags, private, **extra)


METHODS: dict[str, Method] = {m.name: m for m in [
    # idve: the paper as written; idve_code: the authors' gridworld code; idve_gap: our expert-gap rule
    # (paper/DEVIATIONS.md); the ablations are of idve (the paper's objective). The Adam-based four went up one
    # version with the compiled Adam loops (algorithms/tabular/adam_jit.py): the same maths, other rounding.
    # Figures 4, 8 and 9 sweep the three IDVE variants (issue 28: a verdict per variant)
    _tabular("idve", "IDVE", 3, "algorithms.tabular.idve", "IDVEConfig",
             (("table1", 3), ("table6", 3), ("fig3", 2), ("fig4", 1), ("fig8", 1)), private=("objective",),
             stacked=True),
    _tabular("idve_code", "IDVE (authors' code)", 2, "algorithms.tabular.idve", "IDVE_CODE",
             (("table1", 4), ("table6", 4), ("fig3", 3), ("fig4", 2), ("fig8", 2)), private=("objective", "initial"),
             stacked=True),
    _tabular("idve_gap", "IDVE (gap rule)", 1, "algorithms.tabular.idve", "IDVE_GAP",
             (("table1", 5), ("table6", 5), ("fig3", 4), ("fig4", 3), ("fig8", 3)), private=("objective",),
             stacked=True),
    _tabular("idve_wo_s", "IDVE w/o S", 3, "algorithms.tabular.idve", "IDVE_WO_S",
             (("table1", 2), ("table6", 6), ("fig3", 1)), private=("objective", "alpha"),
             stacked=True),  # w/o S is alpha=-inf
    _tabular("idve_wo_a", "IDVE w/o A", 3, "algorithms.tabular.idve", "IDVE_WO_A", (), private=("objective",),
             stacked=True),
    _tabular("fdvl", "Offline RL (f-DVL)", 1, "algorithms.tabular.fdvl", "FDVLConfig",
             (("table1", 1), ("table6", 1), ("fig3", 6))),
    _tabular("iqlearn", "Offline IL (IQ-Learn)", 1, "algorithms.tabular.iqlearn", "IQLearnConfig",
             (("table6", 2), ("fig3", 5)), private=("alpha",)),  # its alpha is the regulariser, not IDVE's clip
]}


def get_method(name: str, source: str = "") -> Method:
    """A built-in method, or a loaded plug-in (``source``: its ``MODULE:ATTR``, loaded where not yet)."""
    return find(METHODS, name, source)
