"""The package's shape, as docs/architecture.md describes it: no import circles, and no top-level
module besides the public surface and the ones the page justifies."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "ahtbench"
ARCHITECTURE = REPO / "docs" / "architecture.md"
PUBLIC_SURFACE = {"__init__", "__main__", "agent", "cli", "errors"}


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package (a package is its
    __init__.py)."""
    modules = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(REPO).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    return modules


def _imported(node: ast.Import | ast.ImportFrom, package: str, modules: dict) -> set[str]:
    """The package's modules an import statement imports (``from a import b`` imports module
    a.b when there is one, else a)."""

    def owner(name: str) -> str | None:  # the longest module prefix of a dotted name
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    if isinstance(node, ast.Import):
        return {m for a in node.names if (m := owner(a.name))}
    base = node.module or ""
    if node.level:  # relative: from the importing module's package, up level - 1
        parts = package.split(".")[: len(package.split(".")) - node.level + 1]
        base = ".".join([*parts, base] if base else parts)
    found = set()
    for alias in node.names:
        sub = f"{base}.{alias.name}"
        found.add(sub if sub in modules else owner(base))
    return found - {None}


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere: at the top, inside functions, under
    TYPE_CHECKING (a lazy import still ties the two modules together)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                deps |= _imported(node, package, modules)
        graph[name] = deps - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_circle_through_a_function_level_import():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]


def test_import_graph_follows_function_level_and_submodule_imports():
    graph = import_graph()
    # `from ahtbench.sandbox.in_process import InProcessSandbox` sits inside Sandbox.__new__
    assert "ahtbench.sandbox.in_process" in graph["ahtbench.sandbox.parent"]
    # `from ahtbench.humans import data as humandata` imports the module, not the package
    assert "ahtbench.humans.data" in graph["ahtbench.train.bc"]


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    found = cycles(graph)
    lines = [
        " <-> ".join(c) + ": " + "; ".join(f"{m} imports {sorted(graph[m] & set(c))}" for m in c)
        for c in found
    ]
    assert not found, "import circles in ahtbench/:\n" + "\n".join(lines)


def _justified_top_level_modules() -> dict[str, str]:
    """The top-level modules docs/architecture.md's table justifies: name -> its one line."""
    block = re.search(
        r"<!-- top-level-modules:start -->(.*?)<!-- top-level-modules:end -->",
        ARCHITECTURE.read_text(),
        re.S,
    )
    assert block, "docs/architecture.md has no top-level-modules block"
    rows = re.findall(r"^\| `(\w+)\.py` \| (.*?) \|$", block.group(1), re.M)
    return dict(rows)


def test_top_level_modules_are_the_public_surface_or_justified_in_architecture_md():
    top = {p.stem for p in PACKAGE.glob("*.py")}
    justified = _justified_top_level_modules()
    unexplained = sorted(top - PUBLIC_SURFACE - set(justified))
    assert not unexplained, (
        f"top-level modules {unexplained} are neither the public surface nor justified in "
        "docs/architecture.md's top-level-modules table: move them into the package of their "
        "concept, or add a one-line reason there"
    )
    stale = sorted(set(justified) - top)
    assert not stale, f"docs/architecture.md justifies modules that no longer exist: {stale}"
    assert all(reason.strip() for reason in justified.values())


def test_every_package_is_on_the_architecture_map():
    text = ARCHITECTURE.read_text()
    packages = sorted(
        p.parent.relative_to(PACKAGE).as_posix()
        for p in PACKAGE.glob("*/__init__.py")
        if p.parent != PACKAGE
    )
    missing = [p for p in packages if f"`{p}/`" not in text]
    assert not missing, f"docs/architecture.md does not describe the packages {missing}"
