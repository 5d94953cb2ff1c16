"""Past the command line, bench.run's options are one typed, frozen object (``bench.options.run_options``)."""

import ast
import dataclasses
from pathlib import Path

import pytest

from bench.options.run_options import RunOptions
from bench.run import build_parser, parse_options

ROOT = Path(__file__).resolve().parent.parent


def test_the_options_hold_the_parsers_defaults_and_every_option():
    """A parser option the dataclass lacks is a TypeError in ``from_args``; a default that drifts fails here."""
    parsed = parse_options(["table1"])
    assert parsed == dataclasses.replace(RunOptions(target="table1"), overrides=parsed.overrides)
    dests = {a.dest for a in build_parser()._actions if a.dest != "help"}
    assert dests == {f.name for f in dataclasses.fields(RunOptions)} - {"overrides"}


def test_the_options_are_frozen_hold_tuples_and_their_resolved_overrides():
    opts = parse_options(["fig8", "--fractions", "0.1,0.5", "--set", "lam=0.4", "--set", "idve.alpha=-1"])
    assert opts.fractions == (0.1, 0.5) and opts.set == ("lam=0.4", "idve.alpha=-1")
    assert opts.overrides.layers and opts.overrides.layers[-2][0] == {"lam": 0.4}
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.out = "elsewhere"


def option_guards(path: Path) -> list[int]:
    """Lines of ``getattr(args, "name", default)``: an untyped namespace guarded field by field."""
    return [node.lineno for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "getattr"
            and len(node.args) == 3 and isinstance(node.args[0], ast.Name) and node.args[0].id in ("args", "opts")]


def test_no_room_of_bench_guards_an_option_with_getattr():
    """Below the command lines (bench/*.py) nothing reads an option with a default of its own."""
    rooms = [p for p in (ROOT / "bench").iterdir() if (p / "__init__.py").exists()]
    assert rooms and {f"{f.relative_to(ROOT)}:{line}" for room in rooms for f in room.rglob("*.py")
                      for line in option_guards(f)} == set()


def test_the_guard_check_finds_a_guard(tmp_path):
    (tmp_path / "m.py").write_text("def f(args):\n    return getattr(args, 'layout', None)\n")
    assert option_guards(tmp_path / "m.py") == [2]
