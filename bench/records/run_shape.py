"""One run shape for both halves of the benchmark.

A run (``GridRun`` in ``bench.runs.gridworld``, ``ContinuousRun`` in ``bench.runs.continuous``) is a frozen dataclass
that says what it computes and where its record lives:

* ``key()``: everything that decides its result: method, the method's algorithm ``version`` (bumped by
  hand when its maths changes), config, data identity (the shipped files' checksums or the generator's
  version), seeds and profile. Its hash names the run's folder, so a record is found again after any
  refactor that changes no maths. The source hash of the code that ran is kept in the record as
  provenance (``code_hash``); a record whose hash differs from the code now is *stale*: ``bench.run
  status`` counts those and ``--rerun-stale`` reruns them.
* ``folder()``: ``results/<kind>/<method>/<env>/<seed(s)>/<key hash>/``, holding ``record.json``.
* ``execute()``: train and evaluate, returning the record (status ``ok`` or ``failed``, never raising; a
  long run returns status ``busy`` instead, saving nothing, while another process holds its ``run.lock``).

The functions below (state, load, save, counts) are the same for every kind of run.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import stat
import sys
from functools import lru_cache
from pathlib import Path

from bench.records.schema import record_problem
from core import code_hash as code_hash_reader
from core.code_hash import code_hash
from core.io import InputFileError, atomic_write_text, config_hash, dumps, os_reason, read_capped

STATES = ("done", "missing", "failed", "corrupt")
# A run's ``code_hash`` follows the imports of its method's module (and of the harness) inside these packages ...
CODE_PACKAGES = ("algorithms",)
# ... but not into the registries: what a passport says (version, config, overrides) enters the run key instead,
# so a new registry line leaves every other method's records current
NOT_CODE = ("algorithms.tabular.registry", "algorithms.deep.registry")
FIRST_PARTY = ("core", "envs", "offline_data", "algorithms", "bench")
BUSY = "busy"           # the status of a run that another process is computing now (never saved)
LOCK_NAME = "run.lock"


class RunBase:
    """What every run shares; subclasses define ``key``, ``folder``, ``config``, ``execute``, ``code_module()``
    (the module of the run's method, its registry entry's ``module``) and ``HARNESS_MODULES`` (the modules besides
    it that decide the result: training loop, evaluation, environment, data), for ``code_hash``."""

    HARNESS_MODULES: tuple = ()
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

    def code_module(self) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def code_hash(self, read=None) -> str:
        """The normalised hash (``core.code_hash``) of the method's module, the harness and what they import inside
        ``CODE_PACKAGES`` (and inside the method's own top-level package when it lives outside ours), read from the
        working tree or by ``read`` (e.g. ``core.code_hash.at_commit``)."""
        return method_code_hash(self.code_module(), tuple(self.HARNESS_MODULES), read)

    def progress(self) -> tuple[float, float] | None:
        """``(share done, seconds so far)`` of an unfinished run that can resume, else None."""
        return None

    def progress_note(self) -> str:
        """How far an unfinished run has got (``""`` where a kind of run does not keep it)."""
        return ""


@lru_cache(maxsize=256)
def _working_tree_hash(module: str, harness: tuple) -> str:
    return method_code_hash(module, harness, code_hash_reader.working_tree)


def method_code_hash(module: str, harness: tuple, read=None) -> str:
    if read is None:
        return _working_tree_hash(module, harness)
    top = module.split(".")[0]
    follow = CODE_PACKAGES if top in FIRST_PARTY else (*CODE_PACKAGES, top)
    return code_hash((module, *harness), follow, read, NOT_CODE)


MAX_RECORD_BYTES = 16 * 2**20     # the largest committed record is ~40 kB


def read_record(path: Path) -> dict | None:
    """A record, or None when it cannot be read (missing, not a regular file, larger than ``MAX_RECORD_BYTES``,
    truncated, not UTF-8, not JSON)."""
    try:
        rec = json.loads(read_capped(path, "record", MAX_RECORD_BYTES).decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    return rec if isinstance(rec, dict) else None


def run_state(run: RunBase) -> str:
    """``done``, ``failed``, ``missing`` or ``corrupt`` (unreadable, not this run's record, or not of the record
    schema: ``bench.records.schema``)."""
    path = run.path()
    if not path.exists():
        return "missing"
    rec = read_record(path)
    if rec is None or rec.get("key_hash") != run.key_hash() or "status" not in rec:
        return "corrupt"
    if record_problem(rec, run) is not None:    # right key, wrong fields (a seed "x", metrics a string)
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
    if record.get("status") == BUSY:     # another process trains this run: its record is that process's to write
        raise ValueError(f"{run.folder()}: a busy result is not a record")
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


def _run_seconds(rec: dict) -> float:
    return float(rec.get("train_wall_s", rec.get("wall_s", 0.0)))


def time_left(runs, remaining=None) -> tuple[float, int, float] | None:
    """One-worker seconds that ``remaining`` (default: the ``runs`` without a done record) still need, how many
    they are, and the longest of them: each at the mean measured time of the done runs of its method among
    ``runs`` (of all of them where its method has none), less the share a resumable one has done (none for a
    forced one, which starts over). None while no run is done (nothing to estimate from)."""
    by_method: dict[str, list[float]] = {}
    for run in runs:
        if run_state(run) == "done":
            by_method.setdefault(run.method, []).append(_run_seconds(read_record(run.path())))
    every = [t for times in by_method.values() for t in times]
    if not every:
        return None
    left, n, longest = 0.0, 0, 0.0
    for run in runs if remaining is None else remaining:
        if remaining is None and run_state(run) == "done":
            continue
        times = by_method.get(run.method) or every
        progress = None if run.force else run.progress()
        this = sum(times) / len(times) * (1.0 - (progress[0] if progress else 0.0))
        left, n, longest = left + this, n + 1, max(longest, this)
    return left, n, longest


def measured_run_time(runs) -> tuple[float, int]:
    """Seconds the done runs took (``train_wall_s``: every piece of a resumed continuous run; else ``wall_s``)
    and how many continuous records predate per-piece timing (their ``wall_s`` is their last piece only)."""
    total, partial = 0.0, 0
    for run in runs:
        if run_state(run) != "done":
            continue
        rec = read_record(run.path())
        total += _run_seconds(rec)
        partial += "train_wall_s" not in rec and "history" in rec
    return total, partial


def dedupe(runs) -> list:
    seen, out = set(), []
    for r in runs:
        if r not in seen:
            seen.add(r)
            out.append(r)
    return out


class HeldLock:
    """A taken ``run.lock``: closing it (or the end of the ``with`` block) clears the holder line and releases the
    lock; the end of the process in any way releases it too (a killed holder's line is left, and ``lock_holder``
    sees that the process is gone)."""

    def __init__(self, handle):
        self.handle = handle

    def close(self) -> None:
        try:
            self.handle.seek(0)
            self.handle.truncate()
        except OSError:
            pass
        self.handle.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class NoLock(HeldLock):
    """Where locks cannot be taken (no ``fcntl``, or a file system without ``flock``): nothing is guarded."""

    def __init__(self):
        super().__init__(None)

    def close(self) -> None:
        pass


_UNLOCKABLE_SAID: set = set()


def _open_lock_file(path: Path):
    """``path`` opened for update: a regular file, never through a link (a link would have us truncate and write
    the file it points at), never blocking on a FIFO; else a one-line ``InputFileError`` naming it."""
    where = f"lock file {str(path)!r}"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0), 0o666)
    except OSError as exc:
        why = "a symbolic link" if exc.errno == errno.ELOOP else os_reason(exc)
        raise InputFileError(f"{where} cannot be used: {why}; only a regular file is (remove it)") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise InputFileError(f"{where} is not a regular file; only a regular file is used (remove it)")
    return os.fdopen(fd, "a+")


def try_lock(folder: Path) -> HeldLock | None:
    """Take ``folder/run.lock`` for this process (``flock``): a :class:`HeldLock`, or None when another process
    holds it. Two processes that train one run would write one checkpoint; a sweep and a figure started side by
    side would. The file holds ``pid host`` of the holder while it is held. Without ``fcntl`` (Windows), or on a
    file system that refuses ``flock``, nothing is locked (said once on stderr) and a :class:`NoLock` comes back."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover
        return NoLock()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    handle = _open_lock_file(path)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    except OSError as exc:      # e.g. ENOLCK / EOPNOTSUPP on some network file systems
        handle.close()
        if folder.parent not in _UNLOCKABLE_SAID:
            _UNLOCKABLE_SAID.add(folder.parent)
            print(f"cannot lock {path} ({exc.strerror or exc}): runs there are not guarded against a second "
                  "process", file=sys.stderr, flush=True)
        return NoLock()
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()} {socket.gethostname()}\n")
    handle.flush()
    return HeldLock(handle)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host exists (one of another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _holds_open(pid: int, path: Path) -> bool:
    """Whether process ``pid`` of this host is alive and (where ``/proc`` tells) has ``path`` open."""
    if not pid_alive(pid):
        return False
    fds = Path(f"/proc/{pid}/fd")
    if not fds.is_dir():
        return True
    target = os.path.realpath(path)
    try:
        return any(os.path.realpath(fd) == target for fd in fds.iterdir())
    except OSError:
        return True


def lock_holder(folder: Path) -> int | None:
    """The pid of the process holding ``folder/run.lock`` now, else None. Takes no lock itself (a probe that
    took one would turn a sweep's worker away): it reads the holder line and, for this host, checks that the
    process is alive and has the file open; a holder on another host (a Dask worker on shared storage) is
    believed."""
    path = Path(folder) / LOCK_NAME
    try:
        words = read_capped(path, "lock file", 4096).decode("utf-8").split()
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not words or not words[0].isdigit():
        return None
    pid = int(words[0])
    if len(words) > 1 and words[1] != socket.gethostname():
        return pid
    return pid if _holds_open(pid, path) else None


def in_progress(runs) -> list[tuple]:
    """``(run, pid)`` for each run without a done record whose lock another process holds now."""
    return [(run, pid) for run in runs if run_state(run) != "done"
            and (pid := lock_holder(run.folder())) is not None]


def describe_run(run) -> str:
    """``method task-or-setting ... [progress]``: one run in a line of text."""
    parts = [str(getattr(run, k)) for k in ("method", "task", "layout", "expert_fraction", "seed") if hasattr(run, k)]
    note = run.progress_note()
    return " ".join(parts) + (f", {note}" if note else "")
