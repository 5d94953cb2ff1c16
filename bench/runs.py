"""One run shape for both halves of the benchmark.

A run (``GridRun`` in ``bench.gridworld``, ``ContinuousRun`` in ``bench.continuous``) is a frozen dataclass
that says what it computes and where its record lives:

* ``key()``: everything that decides its result: method, the method's algorithm ``version`` (bumped by
  hand when its maths changes), config, data identity (the shipped files' checksums or the generator's
  version), seeds and profile. Its hash names the run's folder, so a record is found again after any
  refactor that changes no maths. The source hash of the code that ran is kept in the record as
  provenance (``code_hash``); a record whose hash differs from the code now is *stale*: ``bench.run
  status`` counts those and ``--rerun-stale`` reruns them.
* ``folder()``: ``results/<kind>/<method>/<env>/<seed(s)>/<key hash>/``, holding ``record.json``.
* ``execute()``: train and evaluate, returning the record (status ``ok`` or ``failed``, never raising).

The functions below (state, load, save, counts) are the same for every kind of run.
"""

from __future__ import annotations

import json
from pathlib import Path

from core.io import atomic_write_text, config_hash, dumps
from core.provenance import code_version

STATES = ("done", "missing", "failed", "corrupt")


class RunBase:
    """What every run shares; subclasses define ``key``, ``folder``, ``config``, ``execute`` and
    ``CODE_FILES`` (globs of the source that decides their results, for ``code_hash``)."""

    CODE_FILES: tuple = ()
    results: str
    force: bool

    def key(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def key_hash(self) -> str:
        return config_hash(self.key())

    def folder(self) -> Path:  # pragma: no cover - abstract
        raise NotImplementedError

    def path(self) -> Path:
        return self.folder() / "record.json"

    def code_hash(self) -> str:
        return code_version(tuple(self.CODE_FILES))


def read_record(path: Path) -> dict | None:
    """A record, or None when it cannot be read (missing, truncated, not UTF-8, not JSON)."""
    try:
        rec = json.loads(Path(path).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    return rec if isinstance(rec, dict) else None


def run_state(run: RunBase) -> str:
    """``done``, ``failed``, ``missing`` or ``corrupt`` (unreadable, or not this run's record)."""
    path = run.path()
    if not path.exists():
        return "missing"
    rec = read_record(path)
    if rec is None or rec.get("key_hash") != run.key_hash() or "status" not in rec:
        return "corrupt"
    if rec["status"] == "ok":
        return "done" if "metrics" in rec or "final" in rec else "corrupt"
    return "failed" if rec["status"] == "failed" else "corrupt"


def is_stale(run: RunBase, record: dict) -> bool:
    """A done record made by other code than the code now (its ``code_hash`` differs)."""
    return record.get("code_hash") != run.code_hash()


def needs_run(run: RunBase, rerun_stale: bool = False) -> bool:
    if run.force or run_state(run) != "done":
        return True
    return rerun_stale and is_stale(run, read_record(run.path()))


def save_record(run: RunBase, record: dict) -> None:
    atomic_write_text(run.path(), dumps(record))


def load_records(runs) -> list[dict]:
    return [read_record(r.path()) for r in runs if run_state(r) == "done"]


def status_counts(runs) -> dict:
    """``total, done, missing, failed, corrupt`` and ``stale`` (done records made by other code)."""
    counts = {"total": len(runs), **{s: 0 for s in STATES}, "stale": 0}
    for run in runs:
        state = run_state(run)
        counts[state] += 1
        if state == "done" and is_stale(run, read_record(run.path())):
            counts["stale"] += 1
    return counts


def measured_run_time(runs) -> tuple[float, int]:
    """Seconds the done runs took (``train_wall_s``: every piece of a resumed continuous run; else ``wall_s``)
    and how many continuous records predate per-piece timing (their ``wall_s`` is their last piece only)."""
    total, partial = 0.0, 0
    for run in runs:
        if run_state(run) != "done":
            continue
        rec = read_record(run.path())
        total += float(rec.get("train_wall_s", rec.get("wall_s", 0.0)))
        partial += "train_wall_s" not in rec and "history" in rec
    return total, partial


def dedupe(runs) -> list:
    seen, out = set(), []
    for r in runs:
        if r not in seen:
            seen.add(r)
            out.append(r)
    return out
