"""The code a stage runs, read from the package's source: its imports and registry lookups.

Edges found in the syntax tree of every module of the package:

- **imports**: every ``import``/``from ... import`` anywhere in a module, inside functions
  too (a module runs whole when it is imported, and a function-level import is code the
  stage may run), with the packages above each imported module (their ``__init__`` runs
  first). Imports under ``if TYPE_CHECKING:`` never run and are no edge.
- **lazy exports**: a module-level ``__getattr__`` (PEP 562) imports on attribute access;
  ``from pkg import Name`` of a name ``pkg`` does not define is an edge to the module its
  ``TYPE_CHECKING`` block imports ``Name`` from, else to everything its ``__getattr__``
  may import.
- **lazy references**: a registry names its classes as strings, ``"koopcli.x.y:Name"``
  (also built from a module constant, ``_M + "edmd:EdmdRbf"`` or ``f"{_M}poly:Poly"``), and
  imports one on lookup. A module-level assignment whose value holds such strings is a
  *registry* (``FITTED``, ``SYSTEMS``), read key by key (the keys of the dict in it). Which
  entries of a registry a stage looks up is a matter of its params (a model name, a system
  module), so the caller picks them (``refs`` and ``picked`` of :func:`closure`; see
  ``koopcli.stages.code_digest``); a registry it does not pick is followed whole wherever
  its module is imported. Any other string that names a module of the package, or whose
  constant prefix names a package (``"koopcli.systems." + name``: every module below it),
  is an edge of the module it is in.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE = "koopcli"
REF = re.compile(r"koopcli(?:\.\w+)+(?::\w+)?")
_STRINGY = (ast.Constant, ast.BinOp, ast.JoinedStr, ast.Name)


@dataclass
class Module:
    """One module of the package as its source reads."""

    name: str
    path: Path
    is_package: bool
    imports: set[str] = field(default_factory=set)
    """Modules of the package imported anywhere (not under ``TYPE_CHECKING``, not in a
    module-level ``__getattr__``)."""
    from_names: set[tuple[str, str]] = field(default_factory=set)
    """``(module, name)`` of each ``from module import name`` that is not a submodule."""
    top_names: set[str] = field(default_factory=set)
    """Names bound at module level (definitions, assignments, imports)."""
    consts: dict[str, str] = field(default_factory=dict)
    """Module-level string constants (``_M = "koopcli.models."``), for folding."""
    registries: dict[str, dict[str, set[str]]] = field(default_factory=dict)
    """Registry name -> its keys -> the references under each (key ``*``: no dict)."""
    refs: set[str] = field(default_factory=set)
    """References outside the registries (``koopcli.x.*``: every module below a prefix)."""
    typed: dict[str, str] = field(default_factory=dict)
    """Name -> the module the ``TYPE_CHECKING`` block imports it from."""
    lazy: set[str] = field(default_factory=set)
    """What the module-level ``__getattr__`` may import (modules and references)."""


def module_name(root: Path, path: Path) -> tuple[str, bool]:
    """``(dotted name, is a package)`` of the file ``path`` under package folder ``root``."""
    rel = path.relative_to(root).with_suffix("")
    parts = [root.name, *rel.parts]
    if parts[-1] == "__init__":
        return ".".join(parts[:-1]), True
    return ".".join(parts), False


def parents(name: str) -> Iterator[str]:
    """The packages above dotted ``name`` (``koopcli``, ``koopcli.x`` for ``koopcli.x.y``)."""
    parts = name.split(".")
    for i in range(1, len(parts)):
        yield ".".join(parts[:i])


def fold(node: ast.AST, consts: dict[str, str]) -> tuple[str, bool] | None:
    """The string an expression builds from literals and module constants, as ``(text,
    whole)``: ``whole`` is false when only the leading ``text`` is known (the rest is
    computed); ``None`` for an expression that does not start with a known string."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value, True
    if isinstance(node, ast.Name) and node.id in consts:
        return consts[node.id], True
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        left = fold(node.left, consts)
        if left is None or not left[1]:
            return left
        right = fold(node.right, consts)
        return (left[0] + right[0], right[1]) if right is not None else (left[0], False)
    if isinstance(node, ast.JoinedStr):
        text = ""
        for part in node.values:
            inner = part.value if isinstance(part, ast.FormattedValue) else part
            piece = fold(inner, consts)
            if piece is None or (isinstance(part, ast.FormattedValue) and part.format_spec):
                return (text, False) if text else None
            text += piece[0]
            if not piece[1]:
                return text, False
        return text, True
    return None


def references(nodes: Iterable[ast.AST], consts: dict[str, str], walked: bool = False
               ) -> set[str]:
    """The references built anywhere in ``nodes`` (``walked``: ``nodes`` already holds
    every node, as ``ast.walk`` lists them): whole ones (``koopcli.x:Name``, ``koopcli.x``)
    and package prefixes (``koopcli.x.*``), each string folded once."""
    found: set[str] = set()
    done: set[int] = set()
    every = nodes if walked else (n for top in nodes for n in ast.walk(top))
    for node in every:
        if not isinstance(node, _STRINGY) or id(node) in done:
            continue
        if isinstance(node, ast.Name) and node.id not in consts:
            continue
        if isinstance(node, ast.Constant) and not (isinstance(node.value, str)
                                                   and node.value.startswith(PACKAGE)):
            continue
        folded = fold(node, consts)
        if folded is None:
            continue
        if not isinstance(node, ast.Constant | ast.Name):
            done.update(id(n) for n in ast.walk(node))  # its parts are this one string
        text, whole = folded
        if whole and REF.fullmatch(text):
            found.add(text)
        elif not whole and re.fullmatch(r"koopcli(?:\.\w+)*\.", text):
            found.add(text + "*")
    return found


def _keyed(value: ast.AST, consts: dict[str, str]) -> dict[str, set[str]]:
    """A registry's keys -> their references: the first dict literal in ``value``."""
    for node in ast.walk(value):
        if isinstance(node, ast.Dict):
            out: dict[str, set[str]] = {}
            for key, item in zip(node.keys, node.values, strict=True):
                name = fold(key, consts) if key is not None else None
                refs = references([item], consts)
                if refs:
                    out.setdefault(name[0] if name and name[1] else "*", set()).update(refs)
            return out
    return {"*": references([value], consts)}


def _is_type_checking(stmt: ast.stmt) -> bool:
    """``if TYPE_CHECKING:`` (its imports are for type checkers and never run)."""
    if not isinstance(stmt, ast.If):
        return False
    test = stmt.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _assignment(stmt: ast.stmt) -> tuple[str | None, ast.AST | None]:
    if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(
            stmt.targets[0], ast.Name):
        return stmt.targets[0].id, stmt.value
    if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
        return stmt.target.id, stmt.value
    return None, None


class Package:
    """Every module under ``root`` (the package's folder), parsed once."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.modules: dict[str, Module] = {}
        trees: dict[str, ast.Module] = {}
        for path in sorted(self.root.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            name, is_package = module_name(self.root, path)
            trees[name] = ast.parse(path.read_text(encoding="utf-8"), str(path))
            self.modules[name] = Module(name, path, is_package)
        for name, tree in trees.items():
            self._index(self.modules[name], tree)

    def _absolute(self, module: Module, node: ast.ImportFrom) -> str:
        if not node.level:
            return node.module or ""
        base = module.name if module.is_package else module.name.rpartition(".")[0]
        for _ in range(node.level - 1):
            base = base.rpartition(".")[0]
        return f"{base}.{node.module}" if node.module else base

    def _imports_in(self, module: Module, nodes: Iterable[ast.AST]
                    ) -> tuple[set[str], set[tuple[str, str]]]:
        """Modules and ``(module, name)`` pairs imported by ``nodes`` (every node listed)."""
        mods: set[str] = set()
        names: set[tuple[str, str]] = set()
        for node in nodes:
            if isinstance(node, ast.Import):
                mods.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                source = self._absolute(module, node)
                mods.add(source)
                for alias in node.names:
                    if f"{source}.{alias.name}" in self.modules:  # a submodule
                        mods.add(f"{source}.{alias.name}")
                    elif alias.name != "*":
                        names.add((source, alias.name))
        ours = {m for m in mods if m == PACKAGE or m.startswith(PACKAGE + ".")}
        return ours, {(m, n) for m, n in names if m in ours}

    def _index(self, module: Module, tree: ast.Module) -> None:
        runtime: list[ast.AST] = []   # every node of what runs, walked once
        lazy: list[ast.AST] = []      # every node of a module-level __getattr__
        loose: list[ast.AST] = []     # where references are edges of the module
        for stmt in tree.body:
            nodes = list(ast.walk(stmt))
            if _is_type_checking(stmt):
                for node in nodes:
                    if isinstance(node, ast.ImportFrom):
                        for alias in node.names:
                            module.typed[alias.asname or alias.name] = self._absolute(module,
                                                                                      node)
                continue
            if isinstance(stmt, ast.FunctionDef) and stmt.name == "__getattr__":
                lazy += nodes
                module.top_names.add(stmt.name)
                continue
            runtime += nodes
            if isinstance(stmt, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                module.top_names.add(stmt.name)
            elif isinstance(stmt, ast.Import | ast.ImportFrom):
                module.top_names.update((a.asname or a.name).split(".")[0]
                                        for a in stmt.names)
            target, value = _assignment(stmt)
            if isinstance(stmt, ast.Assign | ast.AnnAssign):
                module.top_names.update(n.id for n in nodes if isinstance(n, ast.Name)
                                        and isinstance(n.ctx, ast.Store))
            if target is not None and value is not None:
                folded = fold(value, module.consts)
                if folded is not None and folded[1]:  # a string constant, maybe a prefix
                    module.consts[target] = folded[0]
                    continue
                if references([value], module.consts):
                    module.registries[target] = _keyed(value, module.consts)
                    continue
            loose += nodes
        module.imports, module.from_names = self._imports_in(module, runtime)
        lazy_imports, _ = self._imports_in(module, lazy)
        module.lazy = lazy_imports | references(lazy, module.consts, walked=True)
        module.refs = references(loose, module.consts, walked=True)


def split_ref(ref: str) -> tuple[str, str]:
    """``"koopcli.x.y:Name"`` -> ``("koopcli.x.y", "Name")`` (``""`` without a name)."""
    module, _, attr = ref.partition(":")
    return module, attr


def closure(package: Package, roots: Iterable[str], refs: Iterable[str] = (),
            picked: Iterable[str] = ()) -> set[str]:
    """The modules ``roots`` (dotted module names) run: their imports and lazy exports,
    their references, the references ``refs`` (``"module:Name"``, ``"module"`` or
    ``"prefix.*"``) and, for every registry not in ``picked`` (``"module:REGISTRY"``), all
    its references."""
    mods = package.modules
    picked = set(picked)
    out: set[str] = set()
    work: list[str] = []

    def add(name: str) -> None:
        for each in (*parents(name), name):
            if each in mods and each not in out:
                out.add(each)
                work.append(each)

    def follow(ref: str) -> None:
        if ref.endswith(".*"):
            for name in mods:
                if name.startswith(ref[:-1]):
                    add(name)
            return
        module = split_ref(ref)[0]
        if module not in mods and module.rpartition(".")[0] in mods:
            module = module.rpartition(".")[0]  # "koopcli.x.attr" written with a dot
        add(module)

    def lazy(source: str, name: str) -> None:
        owner = mods.get(source)
        if owner is None or name in owner.top_names:
            return
        if name in owner.typed:
            add(owner.typed[name])
            return
        for ref in owner.lazy:
            follow(ref)

    for root in roots:
        add(root)
    for ref in refs:
        follow(ref)
    while work:
        module = mods[work.pop()]
        for imported in module.imports:
            add(imported)
        for source, name in module.from_names:
            lazy(source, name)
        for ref in module.refs:
            follow(ref)
        for name, keys in module.registries.items():
            if f"{module.name}:{name}" not in picked:
                for key_refs in keys.values():
                    for ref in key_refs:
                        follow(ref)
    return out
