"""Run a declared list of runs with joblib (2 workers, one BLAS thread each), with progress and
ETA on stderr; every run writes its own record, and runs already recorded are skipped."""

from __future__ import annotations

import sys
import time
from typing import Callable, Sequence

from joblib import Parallel, delayed, parallel_config


def _worker(fn: Callable, spec):
    from algorithms.common import limit_threads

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


def run_all(fn: Callable, specs: Sequence, todo: Callable, jobs: int = 2, label: str = "sweep") -> dict:
    """Call ``fn(spec)`` for each spec where ``todo(spec)`` is true (not yet recorded)."""
    pending = [s for s in specs if todo(s)]
    skipped = len(specs) - len(pending)
    if skipped:
        print(f"[{label}] {skipped} of {len(specs)} runs already recorded, skipped", file=sys.stderr)
    progress = Progress(len(pending), label)
    failed = 0
    if not pending:
        return {"ran": 0, "skipped": skipped, "failed": 0}
    if jobs == 1 or len(pending) < 8:
        for s in pending:
            failed += _worker(fn, s) == "failed"
            progress.update()
    else:
        with parallel_config(backend="loky", inner_max_num_threads=1):
            results = Parallel(n_jobs=jobs, return_as="generator_unordered", batch_size="auto")(
                delayed(_worker)(fn, s) for s in pending)
            for status in results:
                failed += status == "failed"
                progress.update()
    return {"ran": len(pending), "skipped": skipped, "failed": failed}
