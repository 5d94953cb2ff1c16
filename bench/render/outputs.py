"""Where a target's tables and figures go, and the provenance each output file carries.

``paper/`` holds only what the canonical runs make (``is_canonical``); every other run writes to ``--out DIR``
or, by default, ``RESULTS/outputs/<profile-or-gridworld>-<hash of the choices>/``. A non-canonical output
states where it came from: a line in each Markdown / LaTeX file, a ``provenance`` field in each JSON file,
the PNG / PDF metadata (``Description`` / ``Subject``) and ``provenance.json`` beside them (for the CSVs,
whose columns stay fixed). Canonical outputs carry no stamp, so ``paper/`` stays byte-identical.
"""

from __future__ import annotations

import json
from pathlib import Path

from bench.measure.seed_scores import LAST_K
from core.io import atomic_write_text, canonical_json, config_hash, read_json

PAPER_DIR = "paper"
COMMITTED_PROFILE = "standard"     # the continuous profile whose records are committed (results/continuous/)
DEFAULT_SEEDS = 5
CONTINUOUS_TARGETS = ("table2", "fig6", "fig7", "table5")
REPORT_TARGETS = ("report", "all")   # they judge Table 2 from the records of --profile / --tasks
ARENA_TARGET = "table1c"           # the continuous Table 1 (bench.runs.arena): its own profiles, 5 seeds each

_STAMP: dict | None = None        # the provenance of the target being rendered (None: canonical)
_OUT: Path | None = None          # its output folder


def _kind(target: str) -> str:
    return "continuous" if target in (*CONTINUOUS_TARGETS, ARENA_TARGET) else "gridworld"


def deviations(args) -> dict:
    """The choices of ``args`` that differ from the canonical configuration (empty: canonical)."""
    target = args.target or ""
    out = {}
    if args.config:
        out["config"] = str(args.config)
    if args.set:
        out["set"] = list(args.set)
    for name, value in (("lam", args.lam), ("alpha", args.alpha)):
        if value is not None:
            out[name] = value
    if args.methods:
        out["methods"] = args.methods
    if args.pending:
        out["pending"] = True       # the pending definitions of a rerun under way: never paper/
    if args.last_k != LAST_K:
        out["last_k"] = args.last_k   # scores from another number of last evaluations: never paper/'s K
    if target == ARENA_TARGET:           # canonical: the standard profile, the four settings, every method, 5 seeds
        if args.profile != COMMITTED_PROFILE:
            out["profile"] = args.profile
        if args.layout:
            out["layout"] = str(args.layout)
        return out
    if _kind(target) == "continuous" or target in REPORT_TARGETS:
        if target != "table5" and args.profile != COMMITTED_PROFILE:
            out["profile"] = args.profile
        if args.tasks:
            from envs import MUJOCO_TASKS

            tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
            if sorted(set(tasks)) != sorted(MUJOCO_TASKS):
                out["tasks"] = tasks
    if _kind(target) != "continuous":
        if args.seeds != DEFAULT_SEEDS:
            out["seeds"] = args.seeds
        if args.layout or target == "gridworld":
            out["layout"] = str(args.layout)
        if args.fractions:
            out["fractions"] = list(args.fractions)
        if args.expert_fraction != 1.0:
            out["expert_fraction"] = args.expert_fraction
    return out


def is_canonical(args) -> bool:
    """Whether this command is a canonical run, the only kind that may write into ``paper/``.

    Gridworld targets: the default configuration (no ``--config`` / ``--set`` / ``--lam`` / ``--alpha``), every
    default method, setting, expert fraction and the default 5 seeds; the ``gridworld`` target (``--layout``) never
    is. Continuous targets: the profile whose records are committed (``COMMITTED_PROFILE``, ``standard``), all four
    MuJoCo tasks, every method, no overrides. Anything else writes to ``--out`` or ``RESULTS/outputs/...``."""
    return not deviations(args)


def provenance(args) -> dict:
    """What an output came from: target, kind, profile (continuous), the non-canonical choices and their hash."""
    dev = deviations(args)
    kind = _kind(args.target or "")
    out = {"target": args.target or "", "kind": kind, "canonical": not dev}
    if kind == "continuous" or out["target"] in REPORT_TARGETS:
        out["profile"] = args.profile
    out["choices"] = dev
    overrides = args.overrides
    if overrides:
        out["overrides"] = [json.loads(canonical_json({"shared": shared, "per_method": pm, "only": only}))
                            for shared, pm, only in overrides.layers if shared or any(pm.values())]
    out["choices_hash"] = config_hash({"kind": kind, **dev})
    return out


def output_dir(args) -> Path:
    """``--out`` when given (refused when it is ``paper/`` and the run is not canonical); else ``paper/`` for a
    canonical run and ``RESULTS/outputs/<profile-or-gridworld>-<hash>/`` for any other."""
    from bench.options.checks import UsageError

    canonical = is_canonical(args)
    if args.out:
        out = Path(args.out)
        if not canonical and out.resolve() == Path(PAPER_DIR).resolve():
            raise UsageError(f"--out {args.out}: paper/ holds only the canonical runs' outputs; these choices "
                             f"({describe(deviations(args))}) are not canonical: name another folder")
        return out
    if canonical:
        return Path(PAPER_DIR)
    prov = provenance(args)
    if prov["target"] in REPORT_TARGETS:
        name = f"{prov['target']}-{prov.get('profile', COMMITTED_PROFILE)}"
    else:
        name = prov.get("profile", "gridworld") if prov["kind"] == "continuous" else "gridworld"
    return Path(args.results) / "outputs" / f"{name}-{prov['choices_hash']}"


def describe(dev: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in dev.items()) or "canonical"


def begin(args) -> Path:
    """The output folder of this command (``args`` stays as it is: the caller renders with ``out`` set to it), and
    the stamp its files carry until ``end``."""
    global _STAMP, _OUT
    out = output_dir(args)
    _OUT = out
    _STAMP = None if is_canonical(args) else provenance(args)
    return out


def end() -> None:
    global _STAMP, _OUT
    _STAMP, _OUT = None, None


def current_dir() -> Path | None:
    """The output folder ``begin`` resolved for the target being rendered (None outside one)."""
    return _OUT


def stamp() -> dict | None:
    return _STAMP


def stamp_line() -> str:
    """One line naming where a non-canonical output came from ('' for a canonical one)."""
    if _STAMP is None:
        return ""
    parts = [f"profile `{_STAMP['profile']}`"] if "profile" in _STAMP else []
    choices = {k: v for k, v in _STAMP["choices"].items() if k != "profile"}
    if choices or not parts:
        parts.append(describe(choices))
    over = f"; overrides {canonical_json(_STAMP['overrides'])}" if _STAMP.get("overrides") else ""
    return f"Not the canonical run ({', '.join(parts)}{over}; choices hash {_STAMP['choices_hash']})."


def markdown_stamp() -> str:
    line = stamp_line()
    return f"> {line}\n\n" if line else ""


def tex_stamp() -> str:
    line = stamp_line()
    return "% " + line + "\n" if line else ""


def figure_metadata(ext: str) -> dict:
    line = stamp_line()
    if not line:
        return {}
    return {"Description": line} if ext == "png" else {"Subject": line}


def write_sidecar(out_dir: Path, files: list) -> None:
    """``provenance.json`` beside non-canonical outputs (the CSVs and figures it covers listed by name)."""
    if _STAMP is None:
        return
    path = Path(out_dir) / "provenance.json"
    old = {}
    if path.exists():
        try:
            old = read_json(path, "provenance file")
        except ValueError:
            old = {}
        old = old if isinstance(old, dict) and isinstance(old.get("files", {}), dict) else {}
    entry = dict(_STAMP)
    names = sorted({*old.get("files", {}).keys(), *(Path(f).name for f in files)})
    per_file = {**old.get("files", {}), **{Path(f).name: entry for f in files}}
    atomic_write_text(path, json.dumps({"files": {n: per_file[n] for n in names}}, indent=1) + "\n")
