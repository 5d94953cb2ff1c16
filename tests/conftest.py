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


@pytest.fixture(scope="session")
def toy_point_wall(tmp_path_factory):
    """One ``table2 --profile toy`` on point-wall of f-DVL, the paper's IDVE and ``idve_floor`` (1.5k updates x 2
    seeds each), read by the tests of the toy's wall effect (test_toy_profile.py, test_deep_train.py): (output folder,
    results folder, what the command printed on stdout)."""
    import contextlib
    import io

    from bench.run import main

    base = tmp_path_factory.mktemp("toy")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["table2", "--profile", "toy", "--tasks", "point-wall", "--methods", "fdvl,idve_floor,idve",
                     "--jobs", "1", "--results", str(base / "res"), "--out", str(base / "out")])
    assert code == 0
    return base / "out", base / "res", stdout.getvalue()
