"""The suite's own scheduling (tests/conftest.py): the long files it runs first still exist."""

from pathlib import Path

from tests.conftest import LONGEST_FIRST


def test_every_longest_first_file_exists():
    here = Path(__file__).resolve().parent
    missing = [name for name in LONGEST_FIRST if not (here / name).is_file()]
    assert not missing, f"tests/conftest.py LONGEST_FIRST names files that are gone: {missing}"
