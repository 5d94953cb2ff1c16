"""A record's code hash tracks the maths of its method, not the bytes of its folder (issue 27, item 2)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from algorithms.deep.registry import METHODS as DEEP_METHODS
from algorithms.passport import tagged
from core.code_hash import at_commit, code_hash, normalised
from envs import MUJOCO_TASKS

ROOT = Path(__file__).resolve().parent.parent
IDVE_FAMILY = tuple(m for m, spec in DEEP_METHODS.items() if spec.module == "algorithms.deep.idve")
OTHERS = tuple(m for m in DEEP_METHODS if m not in IDVE_FAMILY)


def test_comments_docstrings_and_layout_do_not_count_a_constant_does():
    base = 'def f(x):\n    """Eq 3."""\n    return x * 0.5  # half\n'
    assert normalised(base) == normalised('def f(x):\n\n    # the half of x\n    return (x\n            * 0.5)\n')
    assert normalised(base) != normalised('def f(x):\n    return x * 0.25\n')


def _sources(files: dict):
    return lambda name: (files[name], False) if name in files else None


def test_what_is_hashed_is_what_the_method_imports():
    files = {"pkg.m": "from pkg.lib import used\n\ndef run(x):\n    return used(x)\n",
             "pkg.lib": "K = 2\n\ndef used(x):\n    return K * x\n\ndef unused(x):\n    return x\n"}
    h = code_hash(["pkg.m"], ("pkg",), _sources(files))
    assert code_hash(["pkg.m"], ("pkg",), _sources({**files, "pkg.new": "X = 1\n"})) == h          # a new module
    edited = {**files, "pkg.lib": files["pkg.lib"].replace("return x\n", "return -x\n")}
    assert code_hash(["pkg.m"], ("pkg",), _sources(edited)) == h                                    # not used
    edited = {**files, "pkg.lib": files["pkg.lib"].replace("K = 2", "K = 3")}
    assert code_hash(["pkg.m"], ("pkg",), _sources(edited)) != h                                    # used by used()
    assert code_hash(["pkg.m"], ("pkg",), _sources(files), exclude=("pkg.lib",)) != h


@pytest.fixture(scope="module")
def copy(tmp_path_factory):
    """The code and the committed Table 2 records in a folder of their own (the repository is never edited)."""
    root = tmp_path_factory.mktemp("repo")
    for part in ("core", "envs", "offline_data", "algorithms", "bench", "paper/reference"):
        shutil.copytree(ROOT / part, root / part, ignore=shutil.ignore_patterns("__pycache__"))
    for rec in (ROOT / "results" / "continuous").rglob("record.json"):
        dest = root / rec.relative_to(ROOT)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(rec, dest)
    return root


def status(root: Path, *methods: str) -> dict:
    env = {**os.environ, "IDVE_SHIPPED_DATA": str(ROOT / "datasets" / "mujoco"), "PYTHONDONTWRITEBYTECODE": "1"}
    cmd = [sys.executable, "-m", "bench.run", "status", "table2", "--json"]
    out = subprocess.run(cmd + (["--methods", ",".join(methods)] if methods else []), cwd=root, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_a_comment_docstring_or_new_method_file_leaves_table2_current_a_constant_in_idve_does_not(copy):
    n = len(MUJOCO_TASKS)
    assert status(copy)["stale"] == 0
    idve = copy / "algorithms" / "deep" / "idve.py"
    text = idve.read_text()
    assert '"""' in text and "def _update(self, data" in text
    edited = text.replace('"""', '"""A docstring line added. ', 1).replace(
        "def _update(self, data", "# a comment added\n    def _update(self, data", 1)
    idve.write_text(edited)
    (copy / "algorithms" / "deep" / "newmethod.py").write_text(
        "from algorithms.deep.common import StackedAgent\n\n\nclass New(StackedAgent):\n    pass\n")
    assert status(copy)["stale"] == 0       # the three together (any one that counted would make records stale)
    update = edited.index("def _update(self, data")
    body = edited[update:]
    assert "(dc <= 0)" in body
    idve.write_text(edited[:update] + body.replace("(dc <= 0)", "(dc <= 0.1)", 1))   # a constant in IDVE's update
    assert status(copy, *IDVE_FAMILY)["stale"] == n * len(IDVE_FAMILY)
    assert status(copy, *OTHERS) == {"total": n * len(OTHERS), "done": n * len(OTHERS), "missing": 0, "failed": 0,
                                     "corrupt": 0, "stale": 0}


def test_every_committed_record_is_found_under_its_key(monkeypatch):
    from bench.records.run_shape import run_state
    from bench.runs.continuous import ContinuousRun

    monkeypatch.setenv("IDVE_SHIPPED_DATA", str(ROOT / "datasets" / "mujoco"))     # the run keys name the shipped data
    from algorithms.deep.registry import PENDING

    paths = sorted((ROOT / "results").glob("continuous/*/*/*/*/record.json"))
    current, pending = [], []
    for path in paths:      # a pending definition's record (a rerun under way) is found under its pending key
        rec = json.loads(path.read_text())
        late = rec["method"] in PENDING and rec["key"]["version"] == PENDING[rec["method"]].version
        (pending if late else current).append(path)
        run = ContinuousRun(rec["method"], rec["task"], rec["profile"], results=str(ROOT / "results"),
                            first_seed=rec["seeds"][0], pending=late)
        assert run.key_hash() == rec["key_hash"] and run.path() == path and run_state(run) == "done", path
    assert len(current) == 2 * len(MUJOCO_TASKS) * len(tagged(DEEP_METHODS, "table2"))    # standard and quick
    assert len(pending) <= 2 * len(MUJOCO_TASKS) * len(PENDING)


def test_gridworld_run_keys_are_those_of_before_the_passports():
    from algorithms.tabular.registry import METHODS
    from bench.runs.gridworld import GridRun

    before = {"idve": "fd292375afd6", "idve_code": "1c041f89b85c", "idve_gap": "2a5b8127f6ca",     # main at 7d15880
              "idve_wo_s": "1710c5190098", "idve_wo_a": "75026a26e47f", "fdvl": "8c029d34cef5",
              "iqlearn": "c9fc463bab9f"}
    assert {m: GridRun(m, "setting1", 0.5, 1).key_hash() for m in METHODS} == before


def test_a_restamped_record_has_the_hash_its_commits_code_normalises_to():
    from algorithms.deep.registry import METHODS
    from bench.runs.continuous import ContinuousRun

    paths = (ROOT / "results" / "continuous" / "fdvl" / "blocked-walker").glob("seeds1-5/*/record.json")
    rec = next(r for r in (json.loads(p.read_text()) for p in sorted(paths))       # the current one, not a pending
               if r["key"]["version"] == METHODS["fdvl"].version)
    commit = rec["git_commit"].removesuffix("-dirty")
    if subprocess.run(["git", "cat-file", "-e", f"{commit}^{{commit}}"], cwd=ROOT, capture_output=True).returncode:
        pytest.skip(f"commit {commit} is not in this clone")
    run = ContinuousRun(rec["method"], rec["task"], rec["profile"])
    assert run.code_hash(read=at_commit(commit)) == rec["code_hash"] == run.code_hash()
