"""Where ``bench.tune``'s optuna studies live: a storage opened from a URL (SQLite, journal file, RDB; retried while
two workers race on a new file; an existing file bounded in size), heartbeats from the environment, and the trials of
dead processes marked failed."""

from __future__ import annotations

import os
import socket
import sys
import time
from pathlib import Path

from bench.records.run_shape import pid_alive
from core.io import InputFileError, check_regular_file

# RDB storages: each running trial beats every HEARTBEAT_S; one silent for GRACE_S (its process died) is
# marked FAIL by the next trial that starts. Any storage: a RUNNING trial of a dead process on this host
# (its "worker" attribute, host:pid) is marked FAIL when a tuning process starts.
HEARTBEAT_S, GRACE_S = 30, 120     # defaults of $IDVE_TUNE_HEARTBEAT_S and $IDVE_TUNE_GRACE_S


def heartbeat_and_grace() -> tuple[int, int]:
    """``(heartbeat, grace)`` seconds from ``$IDVE_TUNE_HEARTBEAT_S`` / ``$IDVE_TUNE_GRACE_S``; one line naming
    the variable when one is not a whole number of seconds, or the grace is not longer than the heartbeat."""
    from core.environment import EnvVarError, env_seconds

    try:
        beat = int(env_seconds("IDVE_TUNE_HEARTBEAT_S", HEARTBEAT_S, integer=True))
        grace = int(env_seconds("IDVE_TUNE_GRACE_S", GRACE_S, integer=True, low=beat))
    except EnvVarError as exc:
        raise TuneError(str(exc)) from None
    return beat, grace
MAX_STUDY_BYTES = 16 * 2**30
BUSY_POLL_S = 5.0      # a trial another worker is training: how often to look whether it has finished


class TuneError(ValueError):
    pass


def open_storage(url: str, attempts: int = 4):
    """An optuna storage for ``url``: ``journal:PATH`` (or a path ending in .log / .jsonl) is a
    journal file, anything else an RDB URL (sqlite:///..., postgresql://...). Opening is retried
    a few times: two workers creating one new SQLite file race on its schema."""
    for attempt in range(attempts):
        try:
            return _open_storage(url)
        except TuneError:
            if attempt == attempts - 1:
                raise
            time.sleep(0.5 * (attempt + 1))


def _check_study_file(path: str) -> None:
    """An existing study file (SQLite, journal) must be a regular file of at most ``MAX_STUDY_BYTES``."""
    if Path(path).exists():
        try:
            check_regular_file(path, "study file", MAX_STUDY_BYTES)
        except InputFileError as exc:
            raise TuneError(str(exc)) from None


def _open_storage(url: str):
    import optuna

    beat, grace = heartbeat_and_grace()
    if url.startswith("journal:") or url.endswith((".log", ".jsonl")):
        _check_study_file(url.split(":", 1)[1] if url.startswith("journal:") else url)
    elif url.startswith("sqlite:///"):
        _check_study_file(url[len("sqlite:///"):])
    try:
        if url.startswith("journal:") or url.endswith((".log", ".jsonl")):
            path = url.split(":", 1)[1] if url.startswith("journal:") else url
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            from optuna.storages import JournalStorage
            from optuna.storages.journal import JournalFileBackend

            return JournalStorage(JournalFileBackend(path))
        if url.startswith("sqlite:///"):
            Path(url[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
        import warnings

        with warnings.catch_warnings():   # heartbeat_interval is "experimental" in optuna 4-5
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.storages.RDBStorage(url, engine_kwargs={"connect_args": {"timeout": 60}}
                                              if url.startswith("sqlite") else {},
                                              heartbeat_interval=beat, grace_period=grace)
    except Exception as exc:  # optuna wraps driver errors in many types
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise TuneError(f"cannot open optuna storage {url!r}: {reason}") from None


WORKER = f"{socket.gethostname()}:{os.getpid()}"


def fail_dead_trials(study) -> list[int]:
    """Mark FAIL the RUNNING trials whose process (``worker`` attribute ``host:pid``, this host) is gone,
    e.g. after a SIGKILL, so they are neither left RUNNING nor counted; other hosts' trials are left to
    the RDB heartbeat. Returns the numbers of the trials it failed."""
    import warnings

    import optuna

    with warnings.catch_warnings():    # "experimental" in optuna 4-5: said at every start, nothing for a user to do
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)   # RDB heartbeat: trials silent for the grace period
    host = socket.gethostname()
    failed = []
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        worker = str(t.user_attrs.get("worker", ""))
        whost, _, pid = worker.rpartition(":")
        if whost != host or not pid.isdigit() or int(pid) == os.getpid() or pid_alive(int(pid)):
            continue
        try:
            if study._storage.set_trial_state_values(t._trial_id, state=optuna.trial.TrialState.FAIL):
                failed.append(t.number)
        except optuna.exceptions.UpdateFinishedTrialError:
            pass
    if failed:
        print(f"[tune {study.study_name}] trials {', '.join(map(str, failed))} were left RUNNING by a process "
              f"that died; marked failed", file=sys.stderr)
    return failed
