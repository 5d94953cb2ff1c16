import os

os.environ.setdefault("MPLBACKEND", "Agg")

# Tests see no shipped datasets (datasets/mujoco) unless a test points IDVE_SHIPPED_DATA somewhere itself.
os.environ["IDVE_SHIPPED_DATA"] = os.path.join(os.path.dirname(__file__), "no-shipped-data")


import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def one_thread_per_process():
    """One torch / BLAS thread for the whole run: the suite shares 2 cores with other work, and two threads
    beside another busy process run many times slower."""
    from core.runtime import limit_threads

    limit_threads(1)


# The test files with the longest set-ups and runs (pytest --durations, 2026-12-18), run first: the 2 workers of the
# README's test command take files in collection order (``--no-loadscope-reorder``: xdist would otherwise order them
# by their number of tests), so a long file taken last would leave one worker idle while the other finishes it.
LONGEST_FIRST = ("test_bench.py", "test_sweeps.py", "test_toy_profile.py", "test_rerun_table2.py",
                 "test_bench_continuous.py", "test_gpu_check.py", "test_compiled_update.py", "test_code_hash.py",
                 "test_reliability.py", "test_faults3.py", "test_arena.py")


def pytest_collection_modifyitems(config, items):
    """Run the files of :data:`LONGEST_FIRST` first, in that order; the rest as collected (a stable sort)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FIRST)))
