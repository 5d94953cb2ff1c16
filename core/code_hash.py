"""A hash of the maths a run executed, not of the bytes of its files.

``code_hash(modules)`` hashes each module of ``modules`` and what it imports (at module level or inside a
function) from the modules whose names start with one of ``follow``: a module imported whole, or the definitions of
the names imported from it and what they use in turn. Each is its syntax tree without docstrings, positions or empty
fields: a comment, a docstring, a blank line or a reformatting leaves the hash as it was; a changed constant,
operator or name changes it, and so does a change to anything the method uses; a new module beside it does not.
``read`` says where sources come from: the working tree (``working_tree``) or a git commit (``at_commit``), so a
record's commit can be checked against the code now (``benchmarks/restamp_code_hash.py``).
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import subprocess
from collections.abc import Callable, Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# ``read(module_name)``: ``(source, is_package)`` of that module, or None where there is no such module
Reader = Callable[[str], "tuple[str, bool] | None"]


WHOLE = "*"       # a request for a whole module (``import a.b``, ``from a import b`` where ``b`` is a module)


def _without_docstrings(source: str) -> ast.Module:
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                node.body = node.body[1:] or [ast.Pass()]
    return tree


def normalised(source: str) -> str:
    """The syntax tree of ``source`` as text: docstrings dropped, no line or column numbers, and fields that are
    None or empty left out (so the text does not change between Python versions that add such fields)."""
    return _dump(_without_docstrings(source))


def _dump(node) -> str:
    if isinstance(node, ast.AST):
        fields = [f"{name}={_dump(value)}" for name, value in ast.iter_fields(node)
                  if value is not None and value != []]
        return f"{type(node).__name__}({','.join(fields)})"
    if isinstance(node, list):
        return "[" + ",".join(_dump(v) for v in node) + "]"
    return repr(node)


def _bound(stmt) -> set[str] | None:
    """The names a top-level statement defines, or None for one that does something else (always kept)."""
    if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return {stmt.name}
    if isinstance(stmt, (ast.Import, ast.ImportFrom)):
        return {a.asname or a.name.split(".")[0] for a in stmt.names if a.name != "*"} or None
    targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target] \
        if isinstance(stmt, ast.AnnAssign) else None
    if targets is None:
        return None
    names = set()
    for t in targets:
        elts = t.elts if isinstance(t, ast.Tuple) else [t]
        if not all(isinstance(e, ast.Name) for e in elts):
            return None
        names.update(e.id for e in elts)
    return names


def _used(stmts) -> set[str]:
    return {n.id for s in stmts for n in ast.walk(s) if isinstance(n, ast.Name)}


def _is_main_block(stmt) -> bool:
    """``if __name__ == "__main__":``, which does not run when the module is imported."""
    test = getattr(stmt, "test", None) if isinstance(stmt, ast.If) else None
    return isinstance(test, ast.Compare) and isinstance(test.left, ast.Name) and test.left.id == "__name__" \
        and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in test.comparators)


def _slice(tree: ast.Module, wanted: set[str]) -> list:
    """The top-level statements of ``tree`` that define ``wanted`` (``{WHOLE}``: all of them), the ones they use in
    turn, and every statement that defines nothing (a call at import time, an ``if`` block; not the ``__main__``
    block): in source order."""
    if WHOLE in wanted:
        return list(tree.body)
    defs: dict[str, list] = {}
    chosen = [s for s in tree.body if _bound(s) is None and not _is_main_block(s)]
    for stmt in tree.body:
        for name in _bound(stmt) or ():
            defs.setdefault(name, []).append(stmt)
    todo, seen = [*wanted, *_used(chosen)], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        for stmt in defs.get(name, ()):
            if not any(stmt is c for c in chosen):
                chosen.append(stmt)
                todo.extend(_used([stmt]))
    return [s for s in tree.body if any(s is c for c in chosen)]


def _requests(stmts, module: str, is_package: bool) -> list[tuple[str, str]]:
    """``(module, name)`` pairs the statements import (``name`` WHOLE for a whole module), at module level or
    inside a function; relative imports resolved against ``module``."""
    package = module if is_package else module.rpartition(".")[0]
    out = []
    for node in (n for s in stmts for n in ast.walk(s)):
        if isinstance(node, ast.Import):
            out.extend((a.name, WHOLE) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[:len(parts) - (node.level - 1)]
                base = ".".join([*parts, base] if base else parts)
            out.extend((base, WHOLE if a.name == "*" else a.name) for a in node.names)
    return out


def closure(modules: Iterable[str], follow: tuple[str, ...], read: Reader, exclude: tuple[str, ...] = ()) -> dict:
    """``{module: [statements]}``: the whole of each of ``modules`` and, transitively, what they import from the
    modules inside the ``follow`` packages (``"algorithms"`` is ``algorithms`` and ``algorithms.*``), less
    ``exclude``: a whole module where it is imported as one, else the definitions of the names imported from it
    and what those use (``_slice``)."""
    def inside(name: str) -> bool:
        return any(name == p or name.startswith(p + ".") for p in follow) and name not in exclude

    sources: dict[str, tuple[ast.Module, bool] | None] = {}
    wanted: dict[str, set[str]] = {m: {WHOLE} for m in modules}

    def source(name):
        if name not in sources:
            got = read(name)
            sources[name] = None if got is None else (_without_docstrings(got[0]), got[1])
        return sources[name]

    changed = True
    while changed:
        changed = False
        for name in list(wanted):
            got = source(name)
            if got is None:
                continue
            for mod, attr in _requests(_slice(got[0], wanted[name]), name, got[1]):
                if attr != WHOLE and inside(f"{mod}.{attr}") and source(f"{mod}.{attr}") is not None:
                    mod, attr = f"{mod}.{attr}", WHOLE          # ``from a import b`` where ``b`` is a module
                if not inside(mod) or attr in wanted.get(mod, set()):
                    continue
                wanted.setdefault(mod, set()).add(attr)
                changed = True
    return {name: _slice(sources[name][0], wanted[name]) for name in wanted if source(name) is not None}


def code_hash(modules: Iterable[str], follow: tuple[str, ...], read: Reader | None = None,
              exclude: tuple[str, ...] = ()) -> str:
    """12 hex digits over the normalised statements of :func:`closure` (module names included, in sorted order)."""
    parts = closure(modules, follow, read or working_tree, exclude)
    digest = hashlib.sha256()
    for name in sorted(parts):
        digest.update(name.encode() + b"\0" + _dump(parts[name]).encode() + b"\0")
    return digest.hexdigest()[:12]


def _candidates(module: str) -> tuple[str, str]:
    path = module.replace(".", "/")
    return f"{path}.py", f"{path}/__init__.py"


def working_tree(module: str) -> tuple[str, bool] | None:
    """A module's source: from this repository where it is one of its files, else wherever Python finds it
    (a method from outside the package); None where there is no such source file."""
    plain, package = _candidates(module)
    for rel, is_package in ((plain, False), (package, True)):
        if (ROOT / rel).is_file():
            return (ROOT / rel).read_text(encoding="utf-8"), is_package
    if (ROOT / module.split(".")[0]).is_dir():
        return None             # a package of this repository without that module
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin).read_text(encoding="utf-8"), spec.submodule_search_locations is not None


def at_commit(commit: str, root: Path = ROOT) -> Reader:
    """A reader of this repository's modules as they were at ``commit`` (``git show COMMIT:PATH``)."""
    def read(module: str) -> tuple[str, bool] | None:
        plain, package = _candidates(module)
        for rel, is_package in ((plain, False), (package, True)):
            out = subprocess.run(["git", "show", f"{commit}:{rel}"], cwd=root, capture_output=True, timeout=30)
            if out.returncode == 0:
                return out.stdout.decode("utf-8"), is_package
        return None

    return read
