"""The layers (docs/architecture.md): core -> envs -> offline_data -> algorithms -> bench. No module imports a
layer above its own, not even inside a function; every task reports its cost and violation in ``info``."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ORDER = ["core", "envs", "offline_data", "algorithms", "bench"]


def imports_of(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module


def upward_imports(root: Path = ROOT) -> list[str]:
    bad = []
    for rank, layer in enumerate(ORDER):
        above = set(ORDER[rank + 1:])
        for f in sorted((root / layer).rglob("*.py")):
            for line, module in imports_of(f):
                if module.split(".")[0] in above:
                    bad.append(f"{f.relative_to(root)}:{line} imports {module}")
    return bad


def test_no_module_imports_a_layer_above_its_own():
    assert upward_imports() == []


def test_the_check_catches_a_function_local_upward_import(tmp_path):
    for layer in ORDER:
        (tmp_path / layer).mkdir()
    (tmp_path / "envs" / "bad.py").write_text("def f():\n    from bench.records.store import Store\n    return Store\n")
    assert upward_imports(tmp_path) == ["envs/bad.py:2 imports bench.records.store"]


def test_the_diagram_in_the_docs_names_every_layer():
    text = (ROOT / "docs" / "architecture.md").read_text()
    assert all(f"\n{layer}/" in text for layer in ORDER)


def _first_step_info(env):
    env.reset(seed=0)
    return env.step(env.action_space.sample())[4]


def test_every_task_sets_cost_and_violation():
    import gymnasium

    import envs

    infos = {"gridworld": _first_step_info(gymnasium.make(envs.GRIDWORLD_ID))}
    for name in envs.TOY_TASKS:
        infos[name] = _first_step_info(envs.make_env(name))
    pytest.importorskip("mujoco")
    for name in envs.MUJOCO_TASKS:
        infos[name] = _first_step_info(envs.make_env(name))
    for name, info in infos.items():
        assert "cost" in info and isinstance(info["violation"], bool), name
