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
