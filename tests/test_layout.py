"""The floor plan, checked on the source: the library never imports the run machinery or the
tools, the run machinery never imports the tools, and no import cycle exists anywhere in
`jaxnav/` (imports inside functions count too)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "jaxnav"
RUN = ("jaxnav.run",)
TOOLS = ("jaxnav.cli", "jaxnav.bench", "jaxnav.experiments")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(path: Path, known: set[str]) -> set[str]:
    """The jaxnav modules `path` imports anywhere in its body: `from jaxnav.a import b` names
    module `jaxnav.a.b` when that is a module, else `jaxnav.a` (a package's own `__init__`
    that every submodule import runs is not counted)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [
                f"{node.module}.{alias.name}"
                if f"{node.module}.{alias.name}" in known
                else node.module
                for alias in node.names
            ]
        else:
            continue
        found.update(name for name in names if name in known)
    found.discard(module_name(path))
    return found


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports(path, known) for name, path in mods.items()}


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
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
    return found


def test_the_import_graph_is_read() -> None:
    edges = graph()
    assert "jaxnav.training" in edges and "jaxnav.env" in edges["jaxnav.training"]
    assert "jaxnav.run.loop" in edges["jaxnav.cli.train"]


def test_no_import_cycle_in_jaxnav() -> None:
    assert cycles(graph()) == []


def test_the_cycle_finder_finds_one() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_library_imports_neither_the_run_machinery_nor_the_tools() -> None:
    bad = [
        f"{src} -> {dst}"
        for src, dsts in graph().items()
        if not within(src, RUN + TOOLS)
        for dst in dsts
        if within(dst, RUN + TOOLS)
    ]
    assert bad == []


def test_the_run_machinery_imports_no_tool() -> None:
    bad = [
        f"{src} -> {dst}"
        for src, dsts in graph().items()
        if within(src, RUN)
        for dst in dsts
        if within(dst, TOOLS)
    ]
    assert bad == []


def test_the_tools_load_no_module_by_name() -> None:
    """One convention: modules are imported, never looked up through importlib."""
    for name, path in modules().items():
        if within(name, TOOLS + RUN):
            assert "importlib.import_module" not in path.read_text(), name
