"""A method's passport: everything the bench knows of a method, in one registry entry of one shape for both halves.

A built-in method is a passport in ``algorithms/tabular/registry.py`` or ``algorithms/deep/registry.py``; a method
from outside the package is the same passport in any importable module, named on the command line as
``--methods MODULE:ATTR`` (``docs/extending.md``). ``module`` is which code it is: its record's ``code_hash`` covers
that module and what it imports inside ``algorithms/`` (``bench.records.run_shape``), so an edit elsewhere leaves
its records current. ``entry`` and ``config`` name attributes of ``module`` (strings, so reading a label or a
version imports nothing) or are the objects themselves.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

HALVES = ("tabular", "deep")    # tabular: the gridworld (Tables 1, 6, Figures 3 ...); deep: MuJoCo (Table 2, ...)
LAST = 10**6                    # the place of a tag given without one: after the built-in methods


@dataclass(frozen=True)
class Method:
    name: str
    label: str                  # as in the paper's tables
    version: int                # enters every run key: bumped by hand when the maths changes
    half: str                   # one of HALVES
    module: str                 # the method's code, e.g. "algorithms.deep.idve"
    # tabular: ``train(config, dataset) -> TabularResult``; deep: a ``StackedAgent`` subclass
    entry: str | Callable
    config: str | object        # a config instance or a config class (its defaults), or its name in ``module``
    # the targets it appears in ("table1", "fig3", "table2", ...): every target's method list is derived from these;
    # ("table1", 2) places it second there (the paper's row order), a bare tag after the built-in methods
    tags: tuple = ()
    private: tuple = ()         # config fields that shared overrides leave alone (``bench.options.overrides``)
    # its own per-task (deep) defaults, ((task, ((field, value), ...)), ...), applied after the half's ENV_OVERRIDES
    task_overrides: tuple = ()
    # tabular: runs whose configs give the same ``stack_key(config)`` (not None), on one layout, may be trained
    # together by ``train_stacked(configs, datasets) -> [TabularResult]``, the same numbers as one by one
    # (``bench.runs.gridworld.stacks``); names of attributes of ``module`` or the callables
    stack_key: str | Callable | None = None
    train_stacked: str | Callable | None = None

    def __post_init__(self):
        if self.half not in HALVES:
            raise ValueError(f"method {self.name!r}: half {self.half!r} is not one of {', '.join(HALVES)}")

    def _resolve(self, value):
        return getattr(importlib.import_module(self.module), value) if isinstance(value, str) else value

    def entry_point(self):
        """The train function (tabular) or the agent class (deep)."""
        return self._resolve(self.entry)

    def stack_key_of(self, config):
        """The key that groups this method's runs into one stacked solve (None: not stackable)."""
        return None if self.stack_key is None else self._resolve(self.stack_key)(config)

    def stacked_entry_point(self):
        return self._resolve(self.train_stacked)

    def agent_class(self):
        """The deep half's name for ``entry_point``: the ``StackedAgent`` subclass."""
        return self.entry_point()

    def default_config(self):
        cfg = self._resolve(self.config)
        return cfg() if isinstance(cfg, type) else cfg

    def overrides_for(self, task: str) -> dict:
        return dict(next((dict(v) for t, v in self.task_overrides if t == task), {}))

    def place(self, tag: str) -> int | None:
        """Where this method stands in target ``tag``'s list (None: not in it)."""
        for t in self.tags:
            if t == tag:
                return LAST
            if isinstance(t, tuple) and t[0] == tag:
                return int(t[1])
        return None


def tagged(methods: dict[str, Method], tag: str) -> tuple[str, ...]:
    """The names of the ``methods`` tagged ``tag``, in their places (ties: registry order)."""
    order = list(methods)
    names = [n for n, m in methods.items() if m.place(tag) is not None]
    return tuple(sorted(names, key=lambda n: (methods[n].place(tag), order.index(n))))


# Methods from outside the package loaded in this process (``load``): name -> (passport, "MODULE:ATTR")
PLUGINS: dict[str, tuple[Method, str]] = {}


class PluginError(ValueError):
    """A ``MODULE:ATTR`` that does not name a usable passport (one line naming it)."""


def load(spec: str, half: str, builtin: dict[str, Method]) -> Method:
    """The passport ``MODULE:ATTR`` names, for ``half``; kept in ``PLUGINS`` so that the bench finds it by name.
    ATTR may be one passport, or a dict / tuple of passports of both halves (the one of ``half`` is taken)."""
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise PluginError(f"--methods {spec!r}: a method from outside the package is MODULE:ATTR")
    try:
        obj = importlib.import_module(module)
    except Exception as exc:        # a missing module, or one that fails as it is imported: one line, no traceback
        raise PluginError(f"--methods {spec!r}: cannot import module {module!r} ({type(exc).__name__}: {exc})") \
            from None
    if not hasattr(obj, attr):
        raise PluginError(f"--methods {spec!r}: module {module!r} has no attribute {attr!r}")
    value = getattr(obj, attr)
    entries = [value] if isinstance(value, Method) else \
        list(value.values()) if isinstance(value, dict) else list(value) if isinstance(value, (tuple, list)) else []
    if not entries or not all(isinstance(m, Method) for m in entries):
        raise PluginError(f"--methods {spec!r}: {module}.{attr} is not a method passport "
                          "(algorithms.passport.Method, or a dict / tuple of them)")
    mine = [m for m in entries if m.half == half]
    if not mine:
        raise PluginError(f"--methods {spec!r}: {module}.{attr} is a {entries[0].half} method; this target runs "
                          f"{half} methods")
    method = mine[0]
    if method.name in builtin or ":" in method.name or "/" in method.name:
        raise PluginError(f"--methods {spec!r}: its name {method.name!r} is a built-in method's or not a plain name")
    known = PLUGINS.get(method.name)
    if known is not None and known[1] != spec:
        raise PluginError(f"--methods {spec!r}: the name {method.name!r} is taken by {known[1]}")
    PLUGINS[method.name] = (method, spec)
    return method


def find(methods: dict[str, Method], name: str, source: str = "") -> Method:
    """A built-in method by name, a loaded plug-in by name, or the plug-in ``source`` names (``MODULE:ATTR``:
    a worker process loads it again)."""
    if name in methods:
        return methods[name]
    if name in PLUGINS:
        return PLUGINS[name][0]
    if source:
        half = next(iter(methods.values())).half
        return load(source, half, methods)
    raise ValueError(f"unknown method {name!r}: use one of {', '.join(methods)} or MODULE:ATTR")


def label_of(methods: dict[str, Method], name: str) -> str:
    """The label of a built-in or loaded method; the name itself for a method this process does not know (a
    record of a plug-in read without it)."""
    if name in methods:
        return methods[name].label
    return PLUGINS[name][0].label if name in PLUGINS else name


def source_of(name: str) -> str:
    """``MODULE:ATTR`` of a loaded plug-in, ``""`` for a built-in method."""
    return PLUGINS[name][1] if name in PLUGINS else ""
