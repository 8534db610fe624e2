"""The import structure: no circle between modules, no module using another's private names.

The graph is static: every ``.py`` file of the packages ``model`` and ``service`` and every
script in ``bench/`` is parsed with `ast`, never imported. Every import counts, wherever it
stands: at module level, inside a function, and under ``if TYPE_CHECKING:``. A lazy or
type-only import still ties two modules together (the circle of issue 19 between
``model/evaluation/evaluate.py`` and ``model/training/support.py`` ran through an import
inside a function on one side).

- A circle is a strongly connected set of two or more modules. ``from package import name``
  is an edge to ``package.name`` when that is a module, else to ``package``; a package's
  ``__init__`` is not added to its submodules' imports.
- A private use is ``from X import _name`` or ``X._name`` (``X`` bound by an import) where
  ``X`` is one of the walked modules other than the user itself. Dunder names
  (``__version__``) are not private. Third-party modules and ``tests/`` are not checked.

The walker is tested on synthetic packages in ``tmp_path`` too, so that this test can fail.
"""

import ast
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("model", "service")
SCRIPT_DIRS = ("bench",)

# Known offenders, each commented with who removes it and how. Both empty: nothing is allowed.
ALLOWED_CYCLES: frozenset[frozenset[str]] = frozenset()
ALLOWED_PRIVATE: frozenset[tuple[str, str]] = frozenset()  # (user module, "module._name")


@dataclass(frozen=True)
class PrivateUse:
    """``user`` reaches ``module._name`` at ``line``."""

    user: str
    target: str  # "module._name"
    line: int


def module_names(root: Path, packages: Iterable[str] = PACKAGES,
                 script_dirs: Iterable[str] = SCRIPT_DIRS) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under the packages and script folders."""
    files = [p for d in packages for p in sorted((root / d).rglob("*.py"))]
    files += [p for d in script_dirs for p in sorted((root / d).glob("*.py"))]
    out = {}
    for path in files:
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _source_module(name: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module of ``from ... import``, resolving relative imports."""
    if not node.level:
        return node.module or ""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    base = package[: len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _is_private(attr: str) -> bool:
    return attr.startswith("_") and not (attr.startswith("__") and attr.endswith("__"))


def _dotted(node: ast.expr) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value)
        return None if base is None else f"{base}.{node.attr}"
    return None


def scan_module(name: str, path: Path, modules: dict[str, Path]
                ) -> tuple[set[str], list[PrivateUse]]:
    """The walked modules `name` imports, and its private uses of other modules' names."""
    tree = ast.parse(path.read_text(), filename=str(path))
    imports: set[str] = set()
    private: list[PrivateUse] = []
    bound: dict[str, str] = {}  # local name -> module it refers to
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in modules:
                    imports.add(alias.name)
                if alias.asname:
                    bound[alias.asname] = alias.name
                else:
                    head = alias.name.split(".")[0]
                    bound[head] = head
        elif isinstance(node, ast.ImportFrom):
            source = _source_module(name, path, node)
            for alias in node.names:
                full = f"{source}.{alias.name}"
                if full in modules:
                    imports.add(full)
                    bound[alias.asname or alias.name] = full
                elif source in modules:
                    imports.add(source)
                if _is_private(alias.name) and source in modules and source != name:
                    private.append(PrivateUse(name, full, node.lineno))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            base = _dotted(node.value)
            if base is None:
                continue
            head, _, rest = base.partition(".")
            if head not in bound:
                continue
            target = bound[head] + (f".{rest}" if rest else "")
            if target in modules and target != name:
                private.append(PrivateUse(name, f"{target}.{node.attr}", node.lineno))
    imports.discard(name)
    return imports, private


def import_graph(modules: dict[str, Path]) -> tuple[dict[str, set[str]], list[PrivateUse]]:
    """Module -> the walked modules it imports; and every private cross-module use."""
    graph, private = {}, []
    for name, path in modules.items():
        graph[name], uses = scan_module(name, path, modules)
        private += uses
    return graph, private


def import_cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected sets of two or more modules (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    cycles.append(frozenset(component))
    return cycles


# --- the project ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def project() -> tuple[dict[str, set[str]], list[PrivateUse]]:
    return import_graph(module_names(ROOT))


def test_the_walk_sees_the_whole_project(
        project: tuple[dict[str, set[str]], list[PrivateUse]]) -> None:
    graph, _ = project
    for name in ("model.cli", "model.training.support", "model.evaluation.evaluate",
                 "service.app", "bench.render_speed"):
        assert name in graph
    # a function-level import and a TYPE_CHECKING import are both edges
    assert "model.evaluation.evaluate" in graph["model.training.support"]
    assert "model.body.smpl" in graph["model.evaluation.evaluate"]


def test_no_import_cycle_between_modules(
        project: tuple[dict[str, set[str]], list[PrivateUse]]) -> None:
    graph, _ = project
    cycles = [sorted(c) for c in import_cycles(graph) if c not in ALLOWED_CYCLES]
    assert not cycles, f"import circles: {cycles}"


def test_no_module_uses_another_modules_private_names(
        project: tuple[dict[str, set[str]], list[PrivateUse]]) -> None:
    _, private = project
    offenders = [u for u in private if (u.user, u.target) not in ALLOWED_PRIVATE]
    assert not offenders, "make these names public where they are shared: " + ", ".join(
        f"{u.user}:{u.line} -> {u.target}" for u in offenders)


def test_every_allow_list_entry_is_still_needed(
        project: tuple[dict[str, set[str]], list[PrivateUse]]) -> None:
    graph, private = project
    assert ALLOWED_CYCLES <= set(import_cycles(graph))
    assert ALLOWED_PRIVATE <= {(u.user, u.target) for u in private}


# --- the walker on synthetic packages ------------------------------------------------------


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def _walk(root: Path) -> tuple[dict[str, set[str]], list[PrivateUse]]:
    return import_graph(module_names(root, packages=("pkg",), script_dirs=("scripts",)))


def test_walker_finds_a_circle_through_a_function_level_import(tmp_path: Path) -> None:
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from pkg.b import helper\n",
        "pkg/b.py": "def helper():\n    from pkg import a\n    return a\n",
        "pkg/c.py": "import pkg.a\n",
    })
    graph, _ = _walk(tmp_path)
    assert graph["pkg.b"] == {"pkg.a"}  # `from pkg import a` is an edge to the module pkg.a
    assert import_cycles(graph) == [frozenset({"pkg.a", "pkg.b"})]


def test_walker_finds_a_longer_circle_through_type_checking_and_relative_imports(
        tmp_path: Path) -> None:
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/sub/__init__.py": "",
        "pkg/sub/x.py": "from .y import Y\n",
        "pkg/sub/y.py": "from ..z import Z\nY = 1\n",
        "pkg/z.py": ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                     "    from pkg.sub.x import X\nZ = 1\n"),
        "pkg/leaf.py": "import pkg.z\n",
    })
    graph, _ = _walk(tmp_path)
    assert graph["pkg.sub.y"] == {"pkg.z"}
    assert import_cycles(graph) == [frozenset({"pkg.sub.x", "pkg.sub.y", "pkg.z"})]


def test_walker_accepts_a_graph_without_circles(tmp_path: Path) -> None:
    _write(tmp_path, {
        "pkg/__init__.py": "from pkg.a import A\n",
        "pkg/a.py": "import os\nA = os.sep\n",
        "pkg/b.py": "from pkg import a\nfrom pkg.a import A\n",
        "scripts/run.py": "from pkg.b import a\n",
    })
    graph, private = _walk(tmp_path)
    assert import_cycles(graph) == []
    assert private == []
    assert graph["scripts.run"] == {"pkg.b"}


def test_walker_finds_private_names_imported_or_reached_across_modules(tmp_path: Path) -> None:
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "_secret = 1\n__version__ = '1'\ndef _helper():\n    return _secret\n",
        "pkg/b.py": "from pkg.a import _helper, __version__\n",
        "pkg/c.py": "import pkg.a\nimport pkg.a as alias\nx = pkg.a._secret + alias._secret\n",
        "pkg/d.py": "from pkg import a\ndef f():\n    return a._helper()\n",
        "pkg/e.py": "import os\nclass K:\n    _own = 1\n    def m(self):\n"
                    "        return self._own, os._exit, K._own\n",
        "scripts/tool.py": "from pkg.a import _secret\n",
    })
    _, private = _walk(tmp_path)
    found = sorted((u.user, u.target, u.line) for u in private)
    assert found == [
        ("pkg.b", "pkg.a._helper", 1),
        ("pkg.c", "pkg.a._secret", 3),
        ("pkg.c", "pkg.a._secret", 3),
        ("pkg.d", "pkg.a._helper", 3),
        ("scripts.tool", "pkg.a._secret", 1),
    ]
