"""The continuous (deep) methods: one passport (``algorithms.passport.Method``) per method.

Adding a method is one file in ``algorithms/deep`` (a frozen config dataclass and a ``StackedAgent``
subclass with ``update(data)`` and ``act(obs)``) and one line here, or the same passport in a module of your own
(``--methods MODULE:ATTR``, ``docs/extending.md``). Entries name their module and attributes, so reading labels or
versions does not import torch. ``version`` enters every run key: bump it by hand when the method's maths changes.
Every method here appears in Table 2 and Figure 6 (``tags``, in registry order).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

from algorithms.passport import Method, find
from envs import CONTINUOUS_TASKS

TABLE2 = ("table2", "fig6")

# the substrings of an environment's name under which the DVL code scales rewards (``train_offline.py``: halfcheetah,
# walker2d, hopper; our Walker task is Walker2d's robot)
DVL_NORMALISED_ROBOTS = ("halfcheetah", "walker", "hopper")


def dvl_normalises(env_id: str) -> bool:
    """Whether the DVL code scales this environment's rewards (its test: a substring of the name)."""
    return any(robot in env_id.lower() for robot in DVL_NORMALISED_ROBOTS)


def _deep(name, label, version, module, agent, config, tags=TABLE2, **kw):
    return Method(name, label, version, "deep", module, agent, config, tags, **kw)


METHODS: dict[str, Method] = {m.name: m for m in [
    # the paper as written (issue 11; version 1 was today's idve_floor); fig7 draws its learned cost
    _deep("idve", "IDVE", 2, "algorithms.deep.idve", "IDVE", "IDVEConfig", (*TABLE2, ("fig7", 1))),
    # the authors' code, lambda 0.75 for Ant as in its experiment script
    _deep("idve_code", "IDVE (authors' code)", 1, "algorithms.deep.idve", "IDVE", "IDVE_CODE",
          task_overrides=(("limited-speed-ant", (("lam", 0.75),)),)),
    # ours: the absorbing floor (DEVIATIONS rows 23, 24, 28, 29)
    _deep("idve_floor", "IDVE + floor (ours)", 1, "algorithms.deep.idve", "IDVE", "IDVE_FLOOR"),
    _deep("idve_wo_s", "IDVE w/o S", 2, "algorithms.deep.idve", "IDVE", "IDVE_WO_S"),
    _deep("idve_wo_a", "IDVE w/o A", 2, "algorithms.deep.idve", "IDVE", "IDVE_WO_A"),
    # version 2: the reward scaling of f-DVL's recipe
    _deep("fdvl", "Offline RL (f-DVL)", 2, "algorithms.deep.fdvl", "FDVL", "FDVLConfig"),
    # control: IDVE's reward side and actor with no cost learnt
    _deep("fdvl_chi2", "f-DVL + IDVE actor", 1, "algorithms.deep.fdvl", "FDVL", "FDVL_CHI2"),
    # its alpha is the regulariser, not IDVE's clip; fig7 draws its recovered reward beside IDVE's cost
    _deep("iqlearn", "Offline IL (IQ-Learn)", 1, "algorithms.deep.iqlearn", "IQLearn", "IQLearnConfig",
          (*TABLE2, ("fig7", 2)), private=("alpha",)),
]}


# New definitions of methods whose Table 2 rerun is under way (issue 29: the baselines as their authors' code writes
# them). Their records land in the results store beside the current ones (another version: another run key) through
# ``benchmarks/rerun_table2.py --pending``; ``bench.run status table2 --pending`` counts them. When every one is
# done, each entry replaces its name's in ``METHODS`` (the same passport: the same keys and code hashes) and the
# superseded records go. Until then ``METHODS`` and ``paper/`` are the current, complete Table 2.
PENDING: dict[str, Method] = {m.name: m for m in [
    # version 3: the DVL code (hari-sikchi/DVL offline/, its locomotion script's flags; a profile's batch size applies
    # to it as to every method: equal budgets)
    _deep("fdvl", "Offline RL (f-DVL)", 3, "algorithms.deep.dvl", "DVL", "DVLConfig",
          task_overrides=tuple((t.name, (("reward_scale", "return_range"),)) for t in CONTINUOUS_TASKS.values()
                               if dvl_normalises(t.env_id))),
    # version 2: the authors' code's schedule and wiring too (algorithms.deep.idve_code), lambda 0.75 for Ant
    _deep("idve_code", "IDVE (authors' code)", 2, "algorithms.deep.idve_code", "IDVECode", "IDVE_CODE",
          task_overrides=(("limited-speed-ant", (("lam", 0.75),)),)),
    # version 2: V(s') from the target critic and a constant learning rate, as the IQ-Learn code's offline recipe
    _deep("iqlearn", "Offline IL (IQ-Learn)", 2, "algorithms.deep.iqlearn_code", "IQLearnCode", "IQLearnCodeConfig",
          (*TABLE2, ("fig7", 2)), private=("alpha",)),
]}


# Per-task differences from the defaults, for every method that has the field (Appendix A.3: lambda 0.7 for
# Walker, 0.8 elsewhere).
ENV_OVERRIDES: dict[str, dict] = {"blocked-walker": {"lam": 0.7}}


_PENDING_NOW: set[str] = set()     # names whose PENDING definition ``get_method`` gives (``pending_definitions``)


@contextmanager
def pending_definitions(names):
    """Within it, ``get_method(name)`` gives ``PENDING[name]`` for these ``names``: a pending run's training loop
    (``algorithms.deep.train`` finds its method by name) trains the pending definition."""
    added = {n for n in names if n in PENDING and n not in _PENDING_NOW}
    _PENDING_NOW.update(added)
    try:
        yield
    finally:
        _PENDING_NOW.difference_update(added)


def get_method(name: str, source: str = "", pending: bool = False) -> Method:
    """A built-in method, or a loaded plug-in (``source``: its ``MODULE:ATTR``, loaded where not yet);
    ``pending``: its ``PENDING`` definition where it has one."""
    if (pending or name in _PENDING_NOW) and name in PENDING:
        return PENDING[name]
    return find(METHODS, name, source)


def default_config(method: str, **overrides):
    """The method's default config with the ``overrides`` of fields it has."""
    cfg = get_method(method).default_config()
    fields = set(cfg.__dataclass_fields__)
    return replace(cfg, **{k: v for k, v in overrides.items() if k in fields})
