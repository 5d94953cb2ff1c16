"""Run a declared list of runs on a backend, with progress and ETA on stderr.

Backends: ``joblib`` (local loky workers, one BLAS / torch thread each; default 2 workers) and
``dask`` (the same runs sent to a ``dask.distributed`` scheduler through joblib's Dask backend).
Workers compute a run's record and return it; this process writes it into the results store
(atomically), so the store stays the single place results land and an interrupted sweep loses
at most the runs in flight.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager

BACKENDS = ("joblib", "dask")


class BackendError(ValueError):
    """A backend that cannot be used (one-line message)."""


def _worker(fn: Callable, spec):
    from core.runtime import limit_threads

    limit_threads(1)
    return fn(spec)


class Progress:
    def __init__(self, total: int, label: str, stream=sys.stderr, every_s: float = 1.0):
        self.total, self.label, self.stream, self.every_s = total, label, stream, every_s
        self.done = 0
        self.start = time.perf_counter()
        self._last = 0.0

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self._last >= self.every_s or self.done == self.total:
            self._last = now
            elapsed = now - self.start
            eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
            print(f"[{self.label}] runs {self.done}/{self.total}  elapsed {elapsed:5.1f}s  ETA {eta:5.1f}s",
                  file=self.stream, flush=True)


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
            backend: str = "joblib", scheduler: str | None = None) -> dict:
    """Compute ``fn(spec)`` for each spec where ``todo(spec)`` is true and ``save(spec, result)``
    each result as it arrives. Returns counts ``ran``, ``skipped``, ``failed``."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}: use one of {', '.join(BACKENDS)}")
    pending = [s for s in specs if todo(s)]
    skipped = len(specs) - len(pending)
    if skipped:
        print(f"[{label}] {skipped} of {len(specs)} runs already recorded, skipped", file=sys.stderr)
    if not pending:
        return {"ran": 0, "skipped": skipped, "failed": 0}
    progress = Progress(len(pending), label)
    failed = 0

    def consume(pairs):
        nonlocal failed
        for spec, result in pairs:
            save(spec, result)
            failed += result.get("status") == "failed"
            progress.update()

    if backend == "dask":
        from joblib import Parallel, delayed, parallel_config

        with dask_client(scheduler):
            with parallel_config(backend="dask"):
                gen = Parallel(n_jobs=-1, return_as="generator_unordered")(
                    delayed(_pair)(fn, s) for s in pending)
                consume(gen)
    elif jobs == 1 or len(pending) < 8:
        consume((s, _worker(fn, s)) for s in pending)
    else:
        from joblib import Parallel, delayed, parallel_config

        with parallel_config(backend="loky", inner_max_num_threads=1):
            gen = Parallel(n_jobs=jobs, return_as="generator_unordered", batch_size="auto")(
                delayed(_pair)(fn, s) for s in pending)
            consume(gen)
    return {"ran": len(pending), "skipped": skipped, "failed": failed}


def _pair(fn, spec):
    return spec, _worker(fn, spec)
