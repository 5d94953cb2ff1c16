"""Declared grids of runs: the overrides, seeds and run lists that targets are built from."""

from __future__ import annotations

from pathlib import Path

from algorithms.passport import PluginError, load, source_of
from bench.options.checks import UsageError
from bench.runs.gridworld import GridRun


def parse_methods(text: str | None, methods: dict, half: str, default) -> list[str]:
    """``--methods``: built-in names and ``MODULE:ATTR`` passports from outside the package (loaded here, checked
    to be of ``half``), comma-separated; ``default`` (a list of names) when not given."""
    if not text:
        return list(default)
    names = [m.strip() for m in text.split(",") if m.strip()]
    if not names:
        raise UsageError(f"--methods {text!r}: give a comma-separated list of {', '.join(methods)} or MODULE:ATTR")
    out = []
    for name in names:
        if ":" in name:
            try:
                out.append(load(name, half, methods).name)
            except PluginError as exc:
                raise UsageError(str(exc)) from None
        elif name in methods:
            out.append(name)
        else:
            raise UsageError(f"--methods {text!r}: unknown method {name!r}; use {', '.join(methods)} or MODULE:ATTR "
                             "(a method from outside the package)")
    return list(dict.fromkeys(out))


def method_overrides(args, method: str, cfg, private: tuple = (), **extra) -> tuple:
    """The overrides of ``method`` (from ``--config``, ``--set``, ``--lam``, ``--alpha``; see
    ``bench.options.overrides``) with ``extra`` laid over them, as sorted ``(field, value)`` pairs."""
    ov = args.overrides.for_method(method, cfg, private) if args.overrides else {}
    ov.update(extra)
    return tuple(sorted(ov.items()))


def _overrides(args, method: str, **extra) -> tuple:
    from algorithms.tabular.registry import get_method

    m = get_method(method)
    return method_overrides(args, method, m.default_config(), m.private, **extra)


def _seeds(args) -> list[int]:
    return list(range(1, args.seeds + 1))


def _grid(args, methods, layouts, fractions, overrides_list=None) -> list[GridRun]:
    """Runs of ``methods`` x layouts x fractions x override sets x seeds; ``overrides_list`` entries
    are dicts laid over each method's own overrides."""
    runs = []
    for m in methods:
        for extra in (overrides_list or [{}]):
            ov = _overrides(args, m, **extra)
            runs += [GridRun(m, lay, float(f), seed, ov, results=args.results, force=args.force, source=source_of(m))
                     for lay in layouts for f in fractions for seed in _seeds(args)]
    return runs


def _by(records, *keys):
    groups: dict = {}
    for r in records:
        groups.setdefault(tuple(r[k] if k in r else r["config"].get(k) for k in keys), []).append(r)
    return groups


def _out(args) -> Path:
    return Path(args.out)


