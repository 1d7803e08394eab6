"""The import graph of ``koopcli``: no circle anywhere, and no upward import from the math
packages (``systems``, ``models``, ``observables``, ``control``) into I/O, params, stages or
typer.

The graph is read from the source (the AST), so it sees every import a module can run: at
module level, inside functions (the package imports heavy modules lazily on purpose), under
``if TYPE_CHECKING:`` and relative ones. ``from a.b import c`` is an edge to ``a.b.c`` when
that is a module, else to ``a.b``; the packages a module sits in are not edges of its own
(Python imports them first, whatever the module says). String references that a
:class:`koopcli.registry.Registry` resolves on lookup are not imports: that is what the
registries are for.

Known violations that other work removes are listed by edge below, each with who removes it;
a new violation fails, and so does an entry that no longer holds (remove it from the list).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "koopcli"

MATH = ("koopcli.systems", "koopcli.models", "koopcli.observables", "koopcli.control")
"""Packages below I/O: pure functions and classes on arrays."""
UPWARD = ("koopcli.io", "koopcli.params", "koopcli.stages", "typer")
"""What a math package never imports."""

KNOWN_CYCLE_EDGES: dict[tuple[str, str], str] = {
    # none left: sweep.py <-> report/sweep.py went in issue 33 (the rows and the summary
    # moved to sweep_model.py, below both)
}
"""Edges of today's circles, left to the work that removes them (edge -> who removes it)."""

KNOWN_UPWARD: dict[tuple[str, str], str] = {
    # none left: the recorded importer (systems/recorded/importer.py imported io, params and
    # stages.freshness; sources.py io.store) moved to stages/record_import.py in issue 33
}
"""Upward imports from a math package, left to the work that removes them."""


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported(tree: ast.AST, name: str, is_package: bool, modules: set[str]) -> Iterator[str]:
    """Every module ``tree`` (module ``name``) imports, wherever the import statement is."""
    package = name if is_package else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module or ""
            for alias in node.names:
                full = f"{source}.{alias.name}"
                yield full if full in modules else source


def graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the modules it imports: koopcli's own, and ``typer``; the packages a module
    sits in are left out."""
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    modules = set(files)
    out: dict[str, set[str]] = {}
    for name, path in files.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        targets = set()
        for target in imported(tree, name, path.name == "__init__.py", modules):
            if target == "typer" or target.startswith("typer."):
                targets.add("typer")
            elif target in modules and not name.startswith(target + ".") and target != name:
                targets.add(target)
        out[name] = targets
    return out


@cache
def koopcli_graph() -> dict[str, set[str]]:
    return graph()


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:  # recursion depth is the import depth: a few dozen
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in edges:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


def without(edges: dict[str, set[str]], removed: set[tuple[str, str]]) -> dict[str, set[str]]:
    return {a: {b for b in bs if (a, b) not in removed} for a, bs in edges.items()}


def upward(edges: dict[str, set[str]]) -> set[tuple[str, str]]:
    """Imports from a math package into I/O, params, stages or typer."""
    return {(a, b) for a, bs in edges.items() if a.startswith(MATH) for b in bs
            if b.startswith(UPWARD)}


# --- the checker against cases built for it ------------------------------------------------


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "koopcli"
    for rel, text in {"__init__.py": "", **files}.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_graph_sees_imports_in_functions_type_checking_and_relative(tmp_path: Path) -> None:
    root = _package(tmp_path, {
        "a.py": "def f():\n    from koopcli import b\n",
        "b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .c import X\n",
        "c.py": "from . import a\nimport typer\n",
        "pkg/__init__.py": "from koopcli.pkg.sub import y\n",
        "pkg/sub.py": "from koopcli.pkg import z\nfrom ..a import f\n",
    })
    edges = graph(root)
    assert edges["koopcli.a"] == {"koopcli.b"}
    assert edges["koopcli.b"] == {"koopcli.c"}
    assert edges["koopcli.c"] == {"koopcli.a", "typer"}
    assert edges["koopcli.pkg"] == {"koopcli.pkg.sub"}
    assert edges["koopcli.pkg.sub"] == {"koopcli.a"}  # its own package is not an edge
    assert cycles(edges) == [["koopcli.a", "koopcli.b", "koopcli.c"]]
    assert cycles(without(edges, {("koopcli.c", "koopcli.a")})) == []


def test_the_graph_finds_todays_control_circles_in_the_code_before_issue_33(tmp_path: Path
                                                                             ) -> None:
    # the two control stages and the two control report modules imported each other
    root = _package(tmp_path, {
        "stages/__init__.py": "",
        "stages/control.py": "def run():\n    from koopcli.stages.control_peg import run_peg\n",
        "stages/control_peg.py": "from koopcli.stages.control import load_models\n",
        "report/__init__.py": "",
        "report/control.py": "def s():\n    from koopcli.report.control_peg import peg\n",
        "report/control_peg.py": "def c():\n    from koopcli.report.control import colour\n",
        "control/__init__.py": "",
        "control/config.py": "from koopcli.params import Params\n",
        "params.py": "",
    })
    edges = graph(root)
    assert cycles(edges) == [["koopcli.report.control", "koopcli.report.control_peg"],
                             ["koopcli.stages.control", "koopcli.stages.control_peg"]]
    assert upward(edges) == {("koopcli.control.config", "koopcli.params")}


# --- koopcli itself ----------------------------------------------------------------------


def test_no_import_circle_in_koopcli() -> None:
    edges = koopcli_graph()
    left = cycles(without(edges, set(KNOWN_CYCLE_EDGES)))
    assert not left, ("import circles (break each, or import the shared piece from a module "
                      f"below both): {left}")


@pytest.mark.parametrize("edge", sorted(KNOWN_CYCLE_EDGES))
def test_each_known_circle_edge_still_closes_a_circle(edge: tuple[str, str]) -> None:
    edges = koopcli_graph()
    a, b = edge
    assert b in edges.get(a, set()), f"{a} no longer imports {b}: remove it from the list"
    others = without(edges, set(KNOWN_CYCLE_EDGES) - {edge})
    assert any(a in c and b in c for c in cycles(others)), (
        f"{a} -> {b} closes no circle any more: remove it from KNOWN_CYCLE_EDGES")


def test_no_math_package_imports_io_params_stages_or_typer() -> None:
    bad = upward(koopcli_graph()) - set(KNOWN_UPWARD)
    assert not bad, f"upward imports from systems/models/observables/control: {sorted(bad)}"


def test_each_known_upward_import_still_exists() -> None:
    edges = koopcli_graph()
    stale = [(a, b) for a, b in KNOWN_UPWARD if b not in edges.get(a, set())]
    assert not stale, f"no longer imported: remove them from KNOWN_UPWARD: {stale}"


def test_the_control_package_and_tasks_are_below_io() -> None:
    """The part issue 33 rebuilt: the control package, the tasks in systems/ and the one
    stage; none of the known violations is theirs."""
    edges = koopcli_graph()
    mine = [m for m in edges if m.startswith(("koopcli.control", "koopcli.systems.block",
                                              "koopcli.systems.peg"))]
    assert "koopcli.control.task" in mine and "koopcli.systems.peg.insertion" in mine
    for m in mine:
        assert not {b for b in edges[m] if b.startswith(UPWARD)}, m
    assert "koopcli.stages.control_peg" not in edges and "koopcli.report.control_peg" not in edges
