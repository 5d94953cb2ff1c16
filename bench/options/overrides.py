"""Config overrides from the command line (``--set key=value``, ``--set METHOD.key=value``) and from
``--config FILE`` (JSON), checked against the methods' config dataclasses.

Every field of every method's config is reachable. An override without a method prefix applies to every
method of the target that has the field (a method may keep a field of its own out of the shared ones:
IQ-Learn's ``alpha`` is its regulariser, not IDVE's sparsity clip, and IDVE w/o S *is* ``alpha = -inf``);
``METHOD.key`` applies to that method only. Values are type-checked against the field's annotation: an
unknown field, a value of the wrong type (``"0.45"`` for a float) or one the config rejects gives one
``ConfigError`` line naming the field and what is allowed. JSON has no infinity: a float field takes the
strings ``"-inf"`` / ``"inf"`` (or Python's ``-Infinity``), and no other string.
"""

from __future__ import annotations

import json
import math
import types
import typing
from dataclasses import fields, is_dataclass, replace
from pathlib import Path

from core.io import JSONFileError, read_json


class ConfigError(ValueError):
    """A bad override (one line)."""


def field_types(cfg) -> dict:
    hints = typing.get_type_hints(type(cfg))
    return {f.name: hints.get(f.name, object) for f in fields(cfg)}


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def coerce(name: str, value, tp):
    """``value`` (as read from JSON) as a value of type ``tp``; ConfigError when it is not one."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return None
        for option in options:
            if option is type(None):
                continue
            try:
                return coerce(name, value, option)
            except ConfigError:
                continue
        raise ConfigError(f"{name}={value!r}: expected {' or '.join(_type_name(o) for o in options)}")
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{name}={value!r}: expected true or false")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{name}={value!r}: expected an integer")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if math.isnan(value):
                raise ConfigError(f"{name}={value!r}: expected a number, not NaN")
            return float(value)
        if value in ("-inf", "inf"):
            return float(value)
        raise ConfigError(f"{name}={value!r}: expected a number (or the string \"-inf\")")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{name}={value!r}: expected a string")
    if tp is tuple or origin is tuple:
        if isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return tuple(value)
        raise ConfigError(f"{name}={value!r}: expected a list of integers, e.g. [256, 256]")
    return value


MAX_STEPS = 100_000_000        # any step count, iteration count, buffer or batch size of a run
MAX_ROUNDS = 1_000
MAX_LR = 1.0
MAX_WIDTH, MAX_LAYERS = 65_536, 64
_COUNT_FIELDS = ("max_iter", "refresh_every", "violation_k", "candidates", "batch_size", "buffer_size")


def check_bounds(name: str, value) -> None:
    """One-line ``ConfigError`` for a number out of its range: step counts (fields ``*steps``, iterations, sizes)
    0..``MAX_STEPS``, ``rounds`` 1..``MAX_ROUNDS``, learning rates (``lr``, ``*_lr``) in (0, ``MAX_LR``], network
    widths 1..``MAX_WIDTH`` (at most ``MAX_LAYERS``). A value that is out of range would run for years, overflow
    or fill the memory, and fail only then."""
    field = name.rsplit(".", 1)[-1]
    if field.endswith("steps") or field in _COUNT_FIELDS:
        if not 0 <= value <= MAX_STEPS:
            raise ConfigError(f"{name}={value!r} is outside 0..{MAX_STEPS}")
    elif field == "rounds":
        if not 1 <= value <= MAX_ROUNDS:
            raise ConfigError(f"{name}={value!r} is outside 1..{MAX_ROUNDS}")
    elif field == "lr" or field.endswith("_lr"):
        if not (0.0 < value <= MAX_LR):
            raise ConfigError(f"{name}={value!r} is outside (0, {MAX_LR:g}]: a learning rate")
    elif field == "hidden":
        if not (1 <= len(value) <= MAX_LAYERS and all(1 <= w <= MAX_WIDTH for w in value)):
            raise ConfigError(f"{name}={list(value)!r}: use 1..{MAX_LAYERS} layer widths, each 1..{MAX_WIDTH}")


def apply(method: str, cfg, overrides: dict):
    """``cfg`` with ``overrides`` (field -> JSON value) applied and checked; ConfigError naming the
    field otherwise."""
    if not overrides:
        return cfg
    types_ = field_types(cfg)
    clean = {}
    for key, value in overrides.items():
        if key not in types_:
            raise ConfigError(f"{method}: unknown config field {key!r}; fields: {', '.join(types_)}")
        clean[key] = coerce(f"{method}.{key}", value, types_[key])
        check_bounds(f"{method}.{key}", clean[key])
    try:
        return replace(cfg, **clean)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{method}: {exc}") from None


class Overrides:
    """Shared overrides (every method that has the field, minus the fields a method keeps to itself;
    with ``only``, just the methods listed) and per-method ones. Later layers (``then``) win."""

    def __init__(self, shared: dict | None = None, per_method: dict | None = None, only: tuple | None = None):
        self.layers = [(dict(shared or {}), {m: dict(v) for m, v in (per_method or {}).items()}, only)]

    def then(self, other: Overrides) -> Overrides:
        out = Overrides()
        out.layers = self.layers + other.layers
        return out

    def __bool__(self) -> bool:
        return any(shared or any(pm.values()) for shared, pm, _ in self.layers)

    def for_method(self, method: str, cfg, private: tuple = ()) -> dict:
        names = set(field_types(cfg))
        out = {}
        for shared, per_method, only in self.layers:
            if only is None or method in only:
                out.update({k: v for k, v in shared.items() if k in names and k not in private})
            out.update(per_method.get(method, {}))
        return out

    def check(self, methods: dict) -> None:
        """``methods``: name -> (default config, private fields) of the methods a target runs. Raises
        ConfigError for a shared field no method has, an override for a method not run, or a bad value."""
        known = set()
        for cfg, _ in methods.values():
            known |= set(field_types(cfg))
        for shared, per_method, _only in self.layers:
            for key in shared:
                if key not in known:
                    raise ConfigError(f"unknown config field {key!r}: no method here ({', '.join(methods)}) has "
                                      f"it; fields: {', '.join(sorted(known))}")
            for method in per_method:
                if method not in methods:
                    raise ConfigError(f"override for method {method!r}, which this target does not run "
                                      f"(it runs {', '.join(methods)})")
        for method, (cfg, private) in methods.items():
            apply(method, cfg, self.for_method(method, cfg, private))

    def to_json(self) -> list:
        return [{"shared": s, "per_method": pm, "only": list(o) if o else None} for s, pm, o in self.layers]


def parse_set(items: list[str], method_names) -> Overrides:
    """``--set key=value`` / ``--set METHOD.key=value``; the value is JSON (``0.4``, ``true``,
    ``[64,64]``, ``"-inf"``) or else a bare string (``initial=dataset``, ``alpha=-inf``)."""
    shared, per_method = {}, {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: use key=value or METHOD.key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        try:
            value = json.loads(text)
        except (json.JSONDecodeError, RecursionError):
            value = text
        if "." in key:
            method, field = key.split(".", 1)
            if method not in method_names:
                raise ConfigError(f"--set {item!r}: unknown method {method!r}; methods: {', '.join(method_names)}")
            per_method.setdefault(method, {})[field] = value
        else:
            shared[key] = value
    return Overrides(shared, per_method)


def load_file(path: str, method_names) -> Overrides:
    """``--config FILE``: a JSON object. Keys that are method names hold that method's overrides; a
    ``bench.tune`` file (``{"methods": [...], "overrides": {...}}``) applies its overrides to the methods
    it lists; any other key is a shared override."""
    try:
        data = read_json(Path(path), "config file")
    except JSONFileError as exc:
        raise ConfigError(str(exc)) from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path!r}: expected a JSON object of overrides")
    if "overrides" in data:
        block, methods = data["overrides"], data.get("methods")
        if not isinstance(block, dict):
            raise ConfigError(f"config file {path!r}: 'overrides' must be an object")
        if methods is not None and not (isinstance(methods, list) and
                                        all(isinstance(m, str) and m in method_names for m in methods)):
            raise ConfigError(f"config file {path!r}: 'methods' must list methods from {', '.join(method_names)}")
        return Overrides(block, only=tuple(methods) if methods is not None else None)
    shared, per_method = {}, {}
    for key, value in data.items():
        if key in method_names:
            if not isinstance(value, dict):
                raise ConfigError(f"config file {path!r}: {key!r} must be an object of that method's overrides")
            per_method[key] = value
        else:
            shared[key] = value
    return Overrides(shared, per_method)


def describe(cfg) -> str:
    """One line: the resolved config as JSON."""
    d = cfg.to_dict() if hasattr(cfg, "to_dict") else (vars(cfg) if is_dataclass(cfg) else cfg)
    return json.dumps(d, sort_keys=True, default=str)
