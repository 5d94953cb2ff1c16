"""docs/extending.md holds: a method is one passport, from outside the package (``--methods MODULE:ATTR``) or as one
registry line; every target's method list comes from the passports' tags."""

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from algorithms import passport
from algorithms.deep import registry as deep_registry
from algorithms.passport import Method, tagged
from algorithms.tabular import registry as tabular_registry
from bench.run import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def no_plugins(monkeypatch):
    """Each test loads its plug-ins afresh (a plug-in is kept by name for the process)."""
    monkeypatch.setattr(passport, "PLUGINS", {})


def test_both_halves_have_one_passport_shape_and_targets_take_their_methods_from_tags(monkeypatch):
    from bench.runs import continuous
    from bench.targets import gridworld as grid_targets

    assert all(isinstance(m, Method) for m in [*tabular_registry.METHODS.values(), *deep_registry.METHODS.values()])
    assert grid_targets.TABLE1_METHODS == ("fdvl", "idve_wo_s", "idve", "idve_code", "idve_gap")   # the paper's rows
    assert grid_targets.TABLE6_METHODS == ("fdvl", "iqlearn", "idve", "idve_code", "idve_gap", "idve_wo_s")
    assert grid_targets.FIG3_METHODS == ("idve_wo_s", "idve", "idve_code", "idve_gap", "iqlearn", "fdvl")
    assert continuous.CONT_METHODS == tuple(deep_registry.METHODS)
    new = Method("new", "New", 1, "tabular", "algorithms.tabular.fdvl", "train", "FDVLConfig", tags=("table1",))
    monkeypatch.setitem(tabular_registry.METHODS, "new", new)
    assert tagged(tabular_registry.METHODS, "table1") == (*grid_targets.TABLE1_METHODS, "new")


def load_template(name: str, module_name: str):
    spec = importlib.util.spec_from_file_location(module_name, ROOT / "docs" / "templates" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def test_a_builtin_tabular_method_is_a_passport_and_one_registry_line(tmp_path, monkeypatch):
    load_template("tabular_expert_moves", "template_expert_moves")
    monkeypatch.setitem(tabular_registry.METHODS, "expert_moves", Method(
        "expert_moves", "Expert moves", 1, "tabular", "template_expert_moves", "train", "ExpertMovesConfig"))
    out = tmp_path / "g.json"
    assert main(["gridworld", "--layout", "setting1", "--methods", "expert_moves", "--seeds", "1", "--jobs", "1",
                 "--results", str(tmp_path / "r"), "--out", str(tmp_path / "o"), "--json", str(out)]) == 0
    res = json.loads(out.read_text())["methods"]["expert_moves"]
    assert res["train"]["success_rate"] == 1.0 and res["train"]["violation_rate"] == 0.0   # the expert's own path


def test_a_builtin_deep_method_is_a_passport_and_one_registry_line(tmp_path, monkeypatch):
    pytest.importorskip("torch")
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    monkeypatch.setitem(deep_registry.METHODS, "bc", Method("bc", "BC (expert)", 1, "deep", "bc.deep", "BC",
                                                            "BCConfig"))
    assert main(["table2", "--profile", "smoke", "--tasks", "point-wall", "--methods", "bc", "--jobs", "1",
                 "--set", "bc.policy_lr=0.001", "--results", str(tmp_path / "r"), "--out", str(tmp_path / "o")]) == 0
    (rec_path,) = (tmp_path / "r").glob("continuous/bc/point-wall/*/*/record.json")
    rec = json.loads(rec_path.read_text())
    assert rec["status"] == "ok" and rec["config"]["policy_lr"] == 0.001
    assert "bc_loss" in rec["history"][-1]["losses"]


@pytest.fixture
def outside(tmp_path, monkeypatch):
    """examples/bc copied as a package of another name into a folder outside the repository, put on the path."""
    where = tmp_path / "site"
    shutil.copytree(ROOT / "examples" / "bc", where / "outside_bc", ignore=shutil.ignore_patterns("__pycache__"))
    init = where / "outside_bc" / "__init__.py"
    init.write_text(init.read_text().replace('"bc.tabular"', '"outside_bc.tabular"')
                    .replace('"bc.deep"', '"outside_bc.deep"'))
    monkeypatch.syspath_prepend(str(where))
    return where


def paper_untouched() -> bool:
    out = subprocess.run(["git", "status", "--porcelain", "paper"], cwd=ROOT, capture_output=True, text=True)
    return out.returncode == 0 and out.stdout == ""


def test_a_method_from_outside_the_package_runs_in_table1_and_table2_beside_the_builtin_ones(outside, tmp_path):
    pytest.importorskip("torch")
    results, out1, out2 = tmp_path / "r", tmp_path / "t1", tmp_path / "t2"
    assert main(["table1", "--methods", "fdvl,outside_bc:BC", "--seeds", "1", "--jobs", "1",
                 "--results", str(results), "--out", str(out1)]) == 0
    t1 = pd.read_csv(out1 / "table1.csv")
    assert set(t1[t1.source == "ours"].method) == {"fdvl", "bc"}
    assert "BC (expert)" in (out1 / "table1.md").read_text()
    assert main(["table2", "--profile", "smoke", "--tasks", "point-wall", "--methods", "fdvl,outside_bc:BC",
                 "--jobs", "1", "--results", str(results), "--out", str(out2)]) == 0
    t2 = pd.read_csv(out2 / "table2.csv")
    assert set(t2[t2.source == "ours"].method) == {"fdvl", "bc"}
    assert "BC (expert)" in (out2 / "table2.md").read_text()
    (rec,) = results.glob("continuous/bc/point-wall/*/*/record.json")
    assert json.loads(rec.read_text())["code_hash"]
    assert main(["results", "--results", str(results), "--csv", str(tmp_path / "all.csv")]) == 0
    rows = pd.read_csv(tmp_path / "all.csv")
    assert set(rows[rows.method == "bc"].kind) == {"gridworld", "continuous"}
    assert paper_untouched()


def test_its_code_hash_follows_its_own_package(outside):
    from bench.runs.continuous import ContinuousRun

    run = ContinuousRun("bc", "point-wall", "smoke", source="outside_bc:BC")
    before = run.code_hash(read=passport_reader(outside))
    deep = outside / "outside_bc" / "deep.py"
    deep.write_text(deep.read_text().replace("return -log_prob.mean(-1).sum()", "return -2 * log_prob.mean(-1).sum()"))
    assert run.code_hash(read=passport_reader(outside)) != before


def passport_reader(where: Path):
    """Sources of ``outside_bc.*`` from ``where``, the rest from the working tree (no cache, unlike ``code_hash()``)."""
    from core.code_hash import working_tree

    def read(name):
        if name.split(".")[0] == "outside_bc":
            rel = where / Path(*name.split("."))
            for path, is_package in ((rel.with_suffix(".py"), False), (rel / "__init__.py", True)):
                if path.is_file():
                    return path.read_text(), is_package
            return None
        return working_tree(name)

    return read


@pytest.mark.parametrize("spec, says", [
    ("no_such_module_xyz:BC", "cannot import module 'no_such_module_xyz'"),
    ("outside_bc:Nope", "module 'outside_bc' has no attribute 'Nope'"),
    ("outside_bc:__doc__", "is not a method passport"),
    ("outside_bc.deep:BC", "is not a method passport"),
])
def test_a_bad_module_attr_is_one_line_naming_it(outside, tmp_path, capsys, spec, says):
    assert main(["table1", "--methods", f"fdvl,{spec}", "--seeds", "1", "--results", str(tmp_path / "r"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and spec in err and says in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() and not (tmp_path / "r").exists()


def test_a_method_of_the_other_half_is_one_line(outside, tmp_path, capsys):
    (outside / "only_deep.py").write_text("from outside_bc import BC\n\nDEEP = BC[1]\n")
    assert main(["table1", "--methods", "only_deep:DEEP", "--seeds", "1", "--results", str(tmp_path / "r"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "only_deep:DEEP" in err and "is a deep method" in err
