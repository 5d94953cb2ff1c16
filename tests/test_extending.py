"""docs/extending.md holds: the two method templates, registered with one line each, run through a smoke target."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from algorithms.tabular import registry as tabular_registry
from bench.run import main

ROOT = Path(__file__).resolve().parent.parent


def load_template(name: str, module_name: str):
    spec = importlib.util.spec_from_file_location(module_name, ROOT / "docs" / "templates" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def test_tabular_template_runs_through_the_gridworld_target(tmp_path, monkeypatch, capsys):
    mod = load_template("tabular_expert_moves", "template_expert_moves")
    monkeypatch.setitem(tabular_registry.METHODS, "expert_moves", tabular_registry.TabularMethod(
        "expert_moves", "Expert moves", 1, mod.ExpertMovesConfig(), mod.train))
    out = tmp_path / "g.json"
    assert main(["gridworld", "--layout", "setting1", "--methods", "expert_moves", "--seeds", "1", "--jobs", "1",
                 "--results", str(tmp_path / "r"), "--out", str(tmp_path / "o"), "--json", str(out)]) == 0
    res = json.loads(out.read_text())["methods"]["expert_moves"]
    assert res["train"]["success_rate"] == 1.0 and res["train"]["violation_rate"] == 0.0   # the expert's own path


def test_deep_template_runs_through_the_table2_smoke_target(tmp_path, monkeypatch):
    pytest.importorskip("torch")
    from algorithms.deep import registry as deep_registry

    load_template("deep_bc", "template_deep_bc")
    monkeypatch.setitem(deep_registry.METHODS, "bc",
                        deep_registry.DeepMethod("bc", "BC (expert)", 1, "template_deep_bc", "BC", "BCConfig"))
    assert main(["table2", "--profile", "smoke", "--tasks", "point-wall", "--methods", "bc", "--jobs", "1",
                 "--set", "bc.policy_lr=0.001", "--results", str(tmp_path / "r"), "--out", str(tmp_path / "o")]) == 0
    (rec_path,) = (tmp_path / "r").glob("continuous/bc/point-wall/*/*/record.json")
    rec = json.loads(rec_path.read_text())
    assert rec["status"] == "ok" and rec["config"]["policy_lr"] == 0.001
    assert "bc_loss" in rec["history"][-1]["losses"]
