"""The package's shape: every module described in docs/architecture.md, no import circle.

The import graph is read from the source (every ``from .x import`` / ``import granchaos.x``,
function-level ones included: a circle hidden inside a function is still a circle of the design).
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "granchaos"
DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(SRC.rglob("*.py")):
        rel = p.relative_to(SRC).with_suffix("")
        name = ".".join(rel.parts)
        if name.endswith("__init__"):
            name = name[: -len(".__init__")] or "granchaos"
        out[name] = p
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The granchaos modules `name` imports (module names relative to the package)."""
    package = name.rsplit(".", 1)[0] if "." in name else ""
    if path.name == "__init__.py":
        package = name if name != "granchaos" else ""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join(base + ([node.module] if node.module else []))
            elif node.module and node.module.startswith("granchaos"):
                mod = node.module[len("granchaos."):] if node.module != "granchaos" else ""
            else:
                continue
            targets.append(mod)
            targets += [f"{mod}.{a.name}" if mod else a.name for a in node.names]
        elif isinstance(node, ast.Import):
            targets += [a.name[len("granchaos."):] for a in node.names
                        if a.name.startswith("granchaos.")]
        out |= {t for t in targets if t in known and t != name}
    return out


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of the graph, or None (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state:
                found = visit(v)
                if found:
                    return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if u not in state:
            found = visit(u)
            if found:
                return found
    return None


def test_no_module_imports_itself_through_others():
    mods = _modules()
    known = set(mods) - {"granchaos"}
    graph = {n: _imports(n, p, known) for n, p in mods.items() if n != "granchaos"}
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("name", [n for n in _modules() if n not in ("granchaos", "__main__")])
def test_every_module_has_its_paragraph_in_docs_architecture(name):
    """docs/architecture.md names every module as `module.py` (`kernels/x.py` inside a package, a
    package as `name/`)."""
    text = DOC.read_text()
    package = _modules()[name].name == "__init__.py"
    shown = name.replace(".", "/") + ("/" if package else ".py")
    assert re.search(r"`" + re.escape(shown) + r"`", text), f"{shown} is not in {DOC.name}"


MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
"""Issue 24's limits outside the compiled kernels (kernels/: one loop per kernel is the point):
a module's lines, and a function's lines after its docstring."""


def _function_lengths(source: str) -> dict[str, int]:
    """Qualified name -> lines of each function's body after its docstring."""
    out = {}

    def visit(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef):
                    body = child.body
                    doc = (len(body) > 1 and isinstance(body[0], ast.Expr)
                           and isinstance(body[0].value, ast.Constant)
                           and isinstance(body[0].value.value, str))
                    start = body[1].lineno if doc else body[0].lineno
                    out[name] = child.end_lineno - start + 1
                visit(child, name + ".")

    visit(ast.parse(source), "")
    return out


def _outside_kernels() -> dict[str, Path]:
    return {n: p for n, p in _modules().items() if "kernels" not in p.relative_to(SRC).parts}


def test_function_lengths_counts_bodies_after_the_docstring():
    src = 'def f():\n    """doc\n    more"""\n    a = 1\n    return a\n\nclass C:\n    def g(self):\n        pass\n'
    assert _function_lengths(src) == {"f": 2, "C.g": 1}


def test_no_module_outside_the_kernels_is_over_the_line_limit():
    long = {n: p.read_text().count("\n") for n, p in _outside_kernels().items()}
    assert {n: k for n, k in long.items() if k > MAX_MODULE_LINES} == {}


def test_no_function_outside_the_kernels_is_over_the_line_limit():
    long = {f"{n}.{f}": k for n, p in _outside_kernels().items()
            for f, k in _function_lengths(p.read_text()).items() if k > MAX_FUNCTION_LINES}
    assert long == {}
