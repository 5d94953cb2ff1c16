"""Run a declared list of runs on a backend, with progress and ETA on stderr.

Backends: ``joblib`` (local loky workers, one BLAS / torch thread each; default 2 workers) and
``dask`` (each run submitted as one task to a ``dask.distributed`` scheduler, which places it on
whatever workers it has, one of them or many). Workers compute a run's record and return it; this
process writes it into the results store (atomically) as each arrives, so the store stays the single
place results land and an interrupted sweep loses at most the runs in flight.

Faults: loky workers exit when this process dies (even by SIGKILL: each polls its parent), and are
killed when the sweep stops on an error. A Dask scheduler with no worker, or one that loses every
worker mid-sweep, ends the sweep after ``IDVE_DASK_WORKER_TIMEOUT`` seconds (default 60) with a
one-line :class:`BackendError`; the runs that finished before are saved.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager

BACKENDS = ("joblib", "dask")


class BackendError(ValueError):
    """A backend that cannot be used (one-line message)."""


DEFAULT_DASK_WORKER_TIMEOUT_S = 60.0
PARENT_POLL_S = 0.5


def dask_worker_timeout() -> float:
    """Seconds a Dask sweep waits for a worker (at the start, or after losing every worker):
    ``IDVE_DASK_WORKER_TIMEOUT``, default 60."""
    from core.environment import EnvVarError, env_seconds

    try:
        return env_seconds("IDVE_DASK_WORKER_TIMEOUT", DEFAULT_DASK_WORKER_TIMEOUT_S)
    except EnvVarError as exc:
        raise BackendError(str(exc)) from None


def exit_with_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """Worker initialiser: a daemon thread that ends this process as soon as ``parent_pid`` is no
    longer its parent (the parent died, even by SIGKILL, and this process was re-parented)."""

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(poll_s)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def kill_loky_workers() -> None:
    """Kill the reusable loky executor's workers now (after an error: nothing waits for them)."""
    try:   # the executor joblib made (get_reusable_executor() with other arguments would replace it, waiting)
        from joblib.externals.loky import reusable_executor

        executor = reusable_executor._executor
        if executor is not None:
            executor.shutdown(wait=False, kill_workers=True)
    except Exception:  # noqa: BLE001  (best effort on the way out)
        pass


def _worker(fn: Callable, spec):
    from core.runtime import limit_threads

    limit_threads(1)
    return fn(spec)


class Progress:
    """``[label] runs done/total  elapsed  ETA`` on stderr. The ETA is this sweep's own rate (once two runs are
    done and five seconds gone), or, where ``estimate`` is given, what it returns (seconds left, or None), e.g.
    the measured times of earlier runs of the same methods: hours-long runs give no rate for hours."""

    def __init__(self, total: int, label: str, stream=None, every_s: float = 1.0,
                 estimate: Callable[[], float | None] | None = None):
        self.total, self.label, self.stream, self.every_s, self.estimate = total, label, stream, every_s, estimate
        self.done = 0
        self.start = time.perf_counter()
        self._last = 0.0

    def _eta(self, elapsed: float) -> str:
        if self.estimate is not None:
            try:
                left = self.estimate()
            except Exception:  # noqa: BLE001  (an estimate never stops a sweep)
                left = None
            if left is not None:
                return f"ETA {left:5.0f}s (from measured run times)"
        if self.done >= 2 and elapsed >= 5.0:
            return f"ETA {elapsed / self.done * (self.total - self.done):5.1f}s"
        return "ETA --"

    def show(self) -> None:
        now = time.perf_counter()
        self._last = now
        elapsed = now - self.start
        print(f"[{self.label}] runs {self.done}/{self.total}  elapsed {elapsed:5.1f}s  {self._eta(elapsed)}",
              file=self.stream or sys.stderr, flush=True)     # sys.stderr now, not at import

    def update(self, n: int = 1) -> None:
        self.done += n
        if time.perf_counter() - self._last >= self.every_s or self.done == self.total:
            self.show()


@contextmanager
def dask_client(scheduler: str | None, timeout_s: float = 5.0):
    """A client of the scheduler at ``scheduler`` (``tcp://HOST:PORT``); one-line error when it
    cannot be reached."""
    if not scheduler:
        raise BackendError("--backend dask needs --scheduler tcp://HOST:PORT")
    try:
        from dask.distributed import Client
    except ImportError:  # pragma: no cover
        raise BackendError("--backend dask needs dask.distributed: pip install 'dask[distributed]'") from None
    try:
        client = Client(scheduler, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BackendError(f"cannot reach the Dask scheduler at {scheduler!r}: {reason}") from None
    try:
        yield client
    finally:
        client.close()


def run_all(fn: Callable, specs: Sequence, todo: Callable, save: Callable, jobs: int = 2, label: str = "sweep",
            backend: str = "joblib", scheduler: str | None = None, serial_below: int = 8,
            estimate: Callable[[list], float | None] | None = None,
            group: Callable[[list, int], list] | None = None) -> dict:
    """Compute ``fn(spec)`` for each spec where ``todo(spec)`` is true and ``save(spec, result)``
    each result as it arrives. Fewer than ``serial_below`` pending runs go in this process (worker start-up
    outweighs seconds-long runs; a sweep of minutes-long runs passes 2). A result of status ``busy`` (another
    process computes that run now) is not saved. ``estimate(specs not finished yet)``: seconds left (see
    :class:`Progress`), shown before the first run ends and after each. ``group(pending specs, workers)``: the tasks
    to run instead of one per spec, where a task with ``runs`` (a tuple of specs) computes them all and ``fn`` returns
    their results in that order. Returns counts ``ran``, ``skipped``, ``failed``, ``busy``."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}: use one of {', '.join(BACKENDS)}")
    pending = [s for s in specs if todo(s)]
    skipped = len(specs) - len(pending)
    if skipped:
        print(f"[{label}] {skipped} of {len(specs)} runs already recorded, skipped", file=sys.stderr)
    if not pending:
        return {"ran": 0, "skipped": skipped, "failed": 0, "busy": 0}
    unfinished = list(pending)
    progress = Progress(len(pending), label, estimate=None if estimate is None else lambda: estimate(unfinished))
    progress.show()     # a line now: the first run may take long (a compile, a large setting)
    failed = busy = 0

    tasks = pending if group is None or backend == "dask" else group(pending, 1 if jobs == 1 else jobs)

    def consume(pairs):
        nonlocal failed, busy
        for task, result in _members(pairs):
            _forget(unfinished, task)
            outcome = _take(save, task, result, label)
            busy, failed = busy + (outcome == "busy"), failed + (outcome == "failed")
            progress.update()

    if backend == "dask":
        more_failed, busy = _run_dask(fn, pending, save, progress, scheduler, label)
        failed += more_failed
    elif jobs == 1 or len(pending) < max(serial_below, 2) or len(tasks) < 2:
        consume((s, _worker(fn, s)) for s in tasks)
    else:
        from joblib import Parallel, delayed, parallel_config

        gen = None
        try:
            with parallel_config(backend="loky", inner_max_num_threads=1):
                gen = Parallel(n_jobs=jobs, return_as="generator_unordered", batch_size="auto",
                               initializer=exit_with_parent, initargs=(os.getpid(),))(
                    delayed(_pair)(fn, s) for s in tasks)
                consume(gen)
        except BaseException:
            import warnings

            with warnings.catch_warnings():   # joblib's "N tasks ... have been cancelled": we stop on purpose
                warnings.simplefilter("ignore")
                if gen is not None:
                    gen.close()
                kill_loky_workers()
            raise
    return {"ran": len(pending) - busy, "skipped": skipped, "failed": failed, "busy": busy}


def _members(pairs):
    """(spec, result) of each spec: a task with ``runs`` gives one pair per run."""
    for task, result in pairs:
        runs = getattr(task, "runs", None)
        if runs is None:
            yield task, result
        else:
            yield from zip(runs, result)


def _forget(specs: list, spec) -> None:
    """Drop ``spec`` (or its equal: a worker's result comes back as a copy) from ``specs``."""
    if spec in specs:
        specs.remove(spec)


def _take(save: Callable, spec, result, label: str) -> str:
    """Save one result and say what it was: ``busy`` (another process holds the run: said on stderr, not
    saved), ``failed`` or ``ok``."""
    if isinstance(result, dict) and result.get("status") == "busy":
        what = " ".join(str(result[k]) for k in ("method", "task") if k in result) or repr(spec)
        holder = f" (pid {result['holder']})" if result.get("holder") else ""
        print(f"[{label}] {what}: another process{holder} is running it now; skipped here", file=sys.stderr,
              flush=True)
        return "busy"
    _save(save, spec, result)
    return "failed" if result.get("status") == "failed" else "ok"


def _pair(fn, spec):
    return spec, _worker(fn, spec)


def _dask_task(fn, spec):
    return _worker(fn, spec)


def _run_dask(fn, pending, save, progress, scheduler, label) -> tuple[int, int]:
    """Each run one task on the scheduler (whatever the number of workers); results saved as they
    arrive. Returns the numbers of failed and of busy runs; a one-line :class:`BackendError` when there is no
    worker for ``dask_worker_timeout()`` seconds, at the start or mid-sweep."""
    from dask.distributed import as_completed

    wait_s = dask_worker_timeout()
    failed = saved = busy = 0
    with dask_client(scheduler) as client:
        try:
            client.wait_for_workers(1, timeout=wait_s)
        except (TimeoutError, OSError) as exc:
            if not isinstance(exc, TimeoutError) and "timed out" not in str(exc).lower():
                raise BackendError(f"lost the Dask scheduler at {scheduler!r}: {_first_line(exc)}") from None
            raise BackendError(f"the Dask scheduler at {scheduler!r} has no worker after {wait_s:g} s; start one "
                               f"with `dask worker {scheduler} --nthreads 1` (IDVE_DASK_WORKER_TIMEOUT sets the wait)"
                               ) from None
        futures = {client.submit(_dask_task, fn, spec, pure=False): spec for spec in pending}
        ac = as_completed(futures)
        no_worker_since = None
        while not ac.is_empty():
            batch = ac.next_batch(block=False)
            for fut in batch:
                spec = futures[fut]
                try:
                    result = fut.result()
                except Exception as exc:  # noqa: BLE001  (a task the scheduler gave up on, e.g. KilledWorker)
                    failed += 1
                    print(f"[{label}] run {spec!r} was not computed: {type(exc).__name__}: {_first_line(exc)}",
                          file=sys.stderr, flush=True)
                    progress.update()
                    continue
                outcome = _take(save, spec, result, label)
                busy, failed = busy + (outcome == "busy"), failed + (outcome == "failed")
                saved += outcome != "busy"
                progress.update()
            if batch:
                no_worker_since = None
                continue
            try:
                n_workers = len(client.nthreads())
            except Exception as exc:  # noqa: BLE001  (the scheduler itself went away)
                raise BackendError(f"lost the Dask scheduler at {scheduler!r} after {saved} of {len(pending)} runs "
                                   f"(saved): {_first_line(exc)}") from None
            if n_workers:
                no_worker_since = None
            elif no_worker_since is None:
                no_worker_since = time.monotonic()
            elif time.monotonic() - no_worker_since > wait_s:
                client.cancel(list(futures))
                raise BackendError(f"every Dask worker of {scheduler!r} left and none came back in {wait_s:g} s; "
                                   f"{saved} of {len(pending)} runs finished and are saved, rerun to do the rest")
            time.sleep(0.2)
    return failed, busy


def _save(save: Callable, spec, result) -> None:
    """``save(spec, result)``; an ``OSError`` (read-only store, disk full, a parent that is a file) becomes a
    one-line ``OutputError`` ``cannot write PATH: reason`` (the record is written atomically: nothing half-written)."""
    try:
        save(spec, result)
    except OSError as exc:
        from pathlib import Path

        from bench.options.checks import OutputError, os_reason

        where = Path(exc.filename) if exc.filename else "the results store"
        if isinstance(where, Path) and where.name.endswith(".tmp"):
            where = where.parent          # the temporary file of an atomic write: name its folder
        raise OutputError(f"cannot write {where}: {os_reason(exc)}") from None


def _first_line(exc) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
