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


# bench/'s rooms (docs/architecture.md), lowest first; the command lines (bench/*.py: run, data, tune, speed, readme,
# reference_policies) sit above them all. A room imports only itself and the rooms below it.
BENCH_ROOMS = ["options", "records", "measure", "runs", "execution", "verdicts", "render", "targets"]
COMMAND_LINE = "command line"


def room_of(module: str) -> str | None:
    """The room of a ``bench`` module (``bench.render.tables`` -> ``render``), the command line for a top-level one,
    None outside ``bench``."""
    parts = module.split(".")
    if parts[0] != "bench" or len(parts) < 2:
        return None
    return parts[1] if parts[1] in BENCH_ROOMS else COMMAND_LINE


def _bench_imports(path: Path):
    """(line, module) of every import, function-local ones included; ``from bench import run`` as ``bench.run``."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from ((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module == "bench":
            yield from ((node.lineno, f"bench.{a.name}") for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module


def upward_room_imports(root: Path = ROOT) -> list[str]:
    rank = {room: i for i, room in enumerate([*BENCH_ROOMS, COMMAND_LINE])}
    bad = []
    for f in sorted((root / "bench").rglob("*.py")):
        rel = f.relative_to(root)
        if rel.parts == ("bench", "__init__.py"):
            continue
        mine = room_of(".".join(rel.with_suffix("").parts))
        for line, module in _bench_imports(f):
            theirs = room_of(module)
            if theirs is not None and rank[theirs] > rank[mine]:
                bad.append(f"{rel}:{line} ({mine}) imports {module} ({theirs})")
    return bad


def test_no_bench_room_imports_a_room_above_its_own():
    assert upward_room_imports() == []


def test_every_bench_module_is_in_a_room_or_is_a_command_line():
    """A new module goes into the room of what it holds; a top-level one is a ``python -m bench.X`` command line."""
    bench = ROOT / "bench"
    rooms = {p.name for p in bench.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert rooms == set(BENCH_ROOMS)
    for f in bench.glob("*.py"):
        if f.name != "__init__.py":
            assert 'if __name__ == "__main__":' in f.read_text(), f"{f.name} is top-level but not a command line"


@pytest.mark.parametrize("module, source, room", [
    ("render/bad.py", "def f():\n    from bench.targets.registry import TARGETS\n    return TARGETS\n", "render"),
    ("execution/bad.py", "from bench.render import outputs\n", "execution"),
    ("options/bad.py", "from bench import run\n", "options"),
])
def test_the_room_check_catches_an_upward_import(tmp_path, module, source, room):
    (tmp_path / "bench" / module).parent.mkdir(parents=True)
    (tmp_path / "bench" / module).write_text(source)
    bad = upward_room_imports(tmp_path)
    assert len(bad) == 1 and bad[0].startswith(f"bench/{module}:") and f"({room}) imports" in bad[0]


def test_the_diagram_in_the_docs_names_every_room_in_order():
    text = (ROOT / "docs" / "architecture.md").read_text()
    where = [text.find(f"|  {room}/ ") for room in BENCH_ROOMS]
    assert all(i >= 0 for i in where) and where == sorted(where)


MAX_MODULE_LINES = 400      # one module one job: a longer one holds two (issue 27)


def test_no_bench_module_is_longer_than_the_limit():
    long = {str(f.relative_to(ROOT)): n for f in (ROOT / "bench").rglob("*.py")
            if (n := len(f.read_text().splitlines())) > MAX_MODULE_LINES}
    assert long == {}
