"""Compile the numba kernels of the gridworld once, at set-up, into numba's on-disk cache.

The tabular solvers' compiled loops (``algorithms.tabular.adam_jit``'s Adam kernels, stacked and of one problem, and
``envs.value_iteration_jit``) are compiled on their first call and cached beside their modules (``__pycache__``). On
a fresh clone that first call lands in the first run of ``bench.run table1``, in each of its workers at once (each
compiles the same kernels): seconds of every worker before the first run. ``make setup`` runs this module once, so
the targets and the tests start from the cache. It runs the real code path (stacked solves of two short-schedule
``idve`` and two ``idve_code`` runs on setting 1, one ``idve_wo_a`` run solved alone, the transfer evaluation's
value iteration), so the kernels are compiled for the argument types the runs pass. Nothing is written outside a
temporary folder and numba's cache.

    python -m bench.warm_kernels          # says how long it took (~15 s cold, ~2 s once cached)
"""

from __future__ import annotations

import sys
import tempfile
import time

# a schedule of a few steps: the kernels compile for these types whatever the step counts
SHORT = (("reward_warmup_steps", 20), ("cost_steps", 10), ("reward_steps", 10))


def warm() -> float:
    """Run the compiled paths once; the seconds it took."""
    from bench.runs.gridworld import GridRun, execute_stack, stacks

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="idve-warm-") as tmp:
        runs = [GridRun(method, "setting1", 1.0, seed, overrides=SHORT, results=tmp)
                for method in ("idve", "idve_code") for seed in (1, 2)]
        runs.append(GridRun("idve_wo_a", "setting1", 1.0, 1, overrides=SHORT, results=tmp))  # alone: one problem
        for task in stacks(runs, 1):
            records = execute_stack(getattr(task, "runs", (task,)))
            bad = [r for r in records if r.get("status") != "ok"]
            if bad:
                raise RuntimeError(f"warm-up run failed: {bad[0].get('error')}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    import argparse

    argparse.ArgumentParser(prog="python -m bench.warm_kernels", description=__doc__.split("\n\n")[0]).parse_args(argv)
    from core.runtime import limit_threads

    limit_threads(1)
    try:
        seconds = warm()
    except (RuntimeError, OSError, ValueError) as exc:
        print(f"error: the kernel warm-up failed: {exc}", file=sys.stderr)
        return 1
    print(f"numba kernels compiled and cached ({seconds:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
