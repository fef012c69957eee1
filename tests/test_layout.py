"""The package's shape, read from the source as text (nothing is imported or run): imports go
only downward (no import cycle inside ``jfdi/``, function-level imports included, ``if
TYPE_CHECKING:`` blocks not), subpackage ``__init__`` files import nothing (the public API is
re-exported lazily by ``jfdi/__init__.py``), no function is longer than 120 lines, and the
README stays a user document of at most 300 lines."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "jfdi"
MAX_FUNCTION_LINES = 120
MAX_README_LINES = 300
# The one subpackage __init__ allowed an import: the console script's entry point.
INIT_IMPORTS_ALLOWED = {"jfdi/_cli/__init__.py": {"main"}}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def runtime_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement that can run: module level and inside functions, but not in the
    body of an ``if TYPE_CHECKING:`` (its ``else`` branch does run)."""
    out = []

    def visit(node):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import | ast.ImportFrom):
            out.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module a ``from … import`` names (relative levels resolved)."""
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph(pkg: Path = PKG) -> dict[str, set[str]]:
    """Module → the package modules it imports. Importing ``a.b.c`` also runs the packages
    ``a`` and ``a.b``: edges to them too, except to the importer's own ancestors (they are
    already running, so a package importing its own children is not a cycle)."""
    root = pkg.parent
    paths = {module_name(p, root): p for p in sorted(pkg.rglob("*.py"))}
    graph: dict[str, set[str]] = {m: set() for m in paths}
    for m, path in paths.items():
        is_package = path.name == "__init__.py"
        for node in runtime_imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = _absolute(m, is_package, node)
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            for t in targets:
                parts = t.split(".")
                for i in range(1, len(parts) + 1):
                    dep = ".".join(parts[:i])
                    if dep not in paths or dep == m:
                        continue
                    if m.startswith(dep + "."):  # an ancestor of the importer
                        continue
                    graph[m].add(dep)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle as ``[a, b, …, a]``, or ``[]`` (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def dfs(u):
        state[u] = 1
        path.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                return path[path.index(v) :] + [v]
            if v not in state and (found := dfs(v)):
                return found
        path.pop()
        state[u] = 2
        return []

    for m in sorted(graph):
        if m not in state and (found := dfs(m)):
            return found
    return []


def long_functions(pkg: Path = PKG, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``path:line name (n lines)`` of every function or method (nested ones too) longer than
    ``limit`` lines, ``def`` line to last line."""
    out = []
    for path in sorted(pkg.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > limit:
                    rel = path.relative_to(pkg.parent).as_posix()
                    out.append(f"{rel}:{node.lineno} {node.name} ({n} lines)")
    return out


def init_imports(pkg: Path = PKG) -> dict[str, set[str]]:
    """Subpackage ``__init__.py`` (not the top one) → the names its imports bind."""
    out = {}
    for path in sorted(pkg.rglob("__init__.py")):
        if path.parent == pkg:
            continue
        names = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names |= {a.asname or a.name for a in node.names}
        if names:
            out[path.relative_to(pkg.parent).as_posix()] = names
    return out


# The package itself.


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert not cycle, "import cycle: " + " -> ".join(cycle)


def test_subpackage_inits_import_nothing():
    assert init_imports() == INIT_IMPORTS_ALLOWED


def test_no_function_longer_than_120_lines():
    long = long_functions()
    assert not long, "functions longer than 120 lines:\n" + "\n".join(long)


def test_readme_is_a_short_user_document():
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n <= MAX_README_LINES, (
        f"README.md has {n} lines (at most {MAX_README_LINES}, for users; performance notes go "
        "to benchmarks/README.md)"
    )


# The checks themselves, on small made-up packages.


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / "pkg" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path / "pkg"


def test_check_finds_a_cycle_through_a_function_level_import(tmp_path):
    pkg = _package(
        tmp_path,
        {
            "__init__.py": "",
            "_a/__init__.py": "",
            "_a/x.py": "from .._b.y import f\n",
            "_b/__init__.py": "",
            "_b/y.py": "def f():\n    from .._a import x\n    return x\n",
        },
    )
    cycle = find_cycle(import_graph(pkg))
    assert cycle[0] == cycle[-1] and {"pkg._a.x", "pkg._b.y"} <= set(cycle)


def test_check_ignores_type_checking_and_a_package_importing_its_children(tmp_path):
    pkg = _package(
        tmp_path,
        {
            "__init__.py": "from . import low\n",
            "low.py": (
                "from typing import TYPE_CHECKING\n"
                "if TYPE_CHECKING:\n    from .high import H\nelse:\n    import math\n"
            ),
            "high.py": "from .low import *\nimport pkg\n",
            "sub/__init__.py": "from .m import g\n",
            "sub/m.py": "from . import n\nfrom ..low import *\n",
            "sub/n.py": "",
        },
    )
    graph = import_graph(pkg)
    assert find_cycle(graph) == []
    assert graph["pkg.high"] == {"pkg.low"}
    assert graph["pkg.sub.m"] == {"pkg.sub.n", "pkg.low"}
    # Once the low module really imports the high one, it is a cycle.
    (pkg / "low.py").write_text("def f():\n    import pkg.high\n")
    assert find_cycle(import_graph(pkg)) == ["pkg.low", "pkg.high", "pkg.low"]
    assert init_imports(pkg) == {"pkg/sub/__init__.py": {"g"}}


def test_check_finds_a_cycle_through_a_package_reexport(tmp_path):
    pkg = _package(
        tmp_path,
        {
            "__init__.py": "",
            "_cli/__init__.py": "from .main import main\n",
            "_cli/main.py": "from .._low import f\n",
            "_low.py": "def f():\n    from ._cli import main\n",
        },
    )
    assert find_cycle(import_graph(pkg)) == ["pkg._cli", "pkg._cli.main", "pkg._low", "pkg._cli"]


def test_check_measures_functions_def_line_to_last_line(tmp_path):
    pkg = _package(
        tmp_path,
        {
            "ok.py": "def ok():\n" + "".join(f"    x{i} = {i}\n" for i in range(119)),
            "long.py": "class C:\n    def m(self):\n"
            + "".join(f"        x{i} = {i}\n" for i in range(120)),
        },
    )
    assert long_functions(pkg) == ["pkg/long.py:2 m (121 lines)"]
