"""The package's layers, as the README's layout states them: a module imports only modules of its
own layer or of layers below it, ``eshpc.verify`` (the independent derivations) is imported by
nothing outside itself at run time, and no module imports another module's private name.

Read from the source with :mod:`ast`, so the rules hold for imports inside functions too; imports
under ``if TYPE_CHECKING:`` are annotations only and do not count."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "eshpc"

#: layer of each top-level part of the package, lowest first
LAYERS = {"params": 0, "state": 0, "runmode": 0, "validate": 0, "atomic": 0, "numerics": 0, "paper": 0,
          "model": 1, "reference": 2, "sim": 3, "control": 4, "estimation": 5,
          "teaching": 5, "study": 6, "viz": 7, "__main__": 8, "__init__": 8}


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1] if len(parts) > 2 else parts
    return ".".join(parts)


def _runtime_imports(path: Path):
    """(line, imported module, names) for every import not guarded by TYPE_CHECKING."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    guarded = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                for n in ast.walk(sub):
                    guarded.add(id(n))
    for node in ast.walk(tree):
        if id(node) in guarded:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("eshpc"):
            yield node.lineno, node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("eshpc"):
                    yield node.lineno, a.name, []


SOURCES = sorted(PKG.rglob("*.py"))


def _violations():
    layer_errors, verify_errors, private_errors = [], [], []
    for path in SOURCES:
        me = _module_name(path)
        mine = _part(me)
        for line, target, names in _runtime_imports(path):
            where = f"{path.relative_to(PKG.parent)}:{line}"
            theirs = _part(target) if target != "eshpc" else "__init__"
            if theirs == "verify" and mine != "verify":
                verify_errors.append(f"{where} imports {target} (verification code at run time)")
            elif mine != "verify" and theirs in LAYERS and mine in LAYERS and LAYERS[theirs] > LAYERS[mine]:
                layer_errors.append(f"{where}: {me} (layer {mine}) imports upward {target} (layer {theirs})")
            if mine == "verify" and theirs in LAYERS and LAYERS[theirs] > LAYERS["control"]:
                layer_errors.append(f"{where}: verification code imports {target}")
            for n in names:
                if n.startswith("_") and not n.startswith("__") and target != me:
                    private_errors.append(f"{where} imports the private name {target}.{n}")
    return layer_errors, verify_errors, private_errors


def test_every_source_file_has_a_layer():
    unknown = {_part(_module_name(p)) for p in SOURCES} - set(LAYERS) - {"verify"}
    assert not unknown, f"modules with no layer in LAYERS: {sorted(unknown)}"


@pytest.mark.parametrize("kind", ["layer", "verify", "private"])
def test_import_rules(kind):
    errors = dict(zip(["layer", "verify", "private"], _violations()))[kind]
    assert not errors, "\n".join(errors)


def test_the_checker_sees_a_violation(tmp_path, monkeypatch):
    """The rules can fail: a planted upward, verify and private import are all reported."""
    bad = tmp_path / "eshpc" / "model"
    bad.mkdir(parents=True)
    (bad / "planted.py").write_text("from eshpc.study.flights import fly\n"
                                    "def f():\n    from eshpc.verify.lagrangian import energy\n"
                                    "from eshpc.model.so3 import _secret\n")
    me = sys.modules[__name__]
    monkeypatch.setattr(me, "PKG", tmp_path / "eshpc")
    monkeypatch.setattr(me, "SOURCES", [bad / "planted.py"])
    layer, verify, private = _violations()
    assert len(layer) == 1 and len(verify) == 1 and len(private) == 1


def _import_graph() -> dict[str, set[str]]:
    """module -> the package modules it imports at run time (function-local imports included)."""
    names = {_module_name(p) for p in SOURCES}
    graph: dict[str, set[str]] = {}
    for path in SOURCES:
        me = _module_name(path)
        out = graph.setdefault(me, set())
        for _, target, imported in _runtime_imports(path):
            # "from eshpc.study import table1" imports the module eshpc.study.table1
            subs = {f"{target}.{n}" for n in imported if f"{target}.{n}" in names}
            out |= subs or ({target} if target in names else set())
        out.discard(me)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected group of more than one module (Tarjan), as a sorted list."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_no_module_imports_itself_through_others():
    """No circle of imports anywhere, inside a layer too (the layer rule cannot see those); a
    package's __init__ that re-exports its own submodules is not a circle of its submodules."""
    graph = _import_graph()
    for pkg in [m for m in graph if any(k.startswith(m + ".") for k in graph)]:
        for m, deps in graph.items():  # a submodule importing its package's __init__ is fine
            if m.startswith(pkg + "."):
                deps.discard(pkg)
    cycles = _cycles(graph)
    assert not cycles, "import circles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_circle_check_sees_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _unexplained_local_imports(paths) -> list[str]:
    """Imports of the package's own modules inside a function that do not say why on their line
    (``# local: <reason>``): a function-local import hides the import graph, so it is kept only
    where an optional dependency or the start-up time needs it, and says which."""
    found = []
    for path in paths:
        lines = path.read_text(encoding="utf-8").splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if (isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("eshpc")
                        and "# local:" not in lines[node.end_lineno - 1]):
                    found.append(f"{path.name}:{node.lineno} ({fn.name}): {lines[node.lineno - 1].strip()}")
    return found


def test_function_local_imports_say_why():
    found = _unexplained_local_imports(SOURCES)
    assert not found, "function-local imports without a '# local: <reason>':\n" + "\n".join(found)


def test_the_local_import_check_sees_one(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def a():\n    from eshpc.state import X\n"
                 "def b():\n    from eshpc.state import X  # local: a reason\n")
    assert _unexplained_local_imports([f]) == ["m.py:2 (a): from eshpc.state import X"]
