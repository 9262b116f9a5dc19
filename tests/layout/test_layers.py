"""The architecture the folder tree shows: a core without import circles that knows no
plugin, and plugins that reach each other only through their kind's private modules."""

from __future__ import annotations

import ast
from pathlib import Path

from fixtures.sandbox import REPO

CORE, PLUGINS = REPO / "tocd_bench", REPO / "plugins"


def _module(path: Path, root: Path, package: str) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join([package, *parts[:-1]] if parts[-1] == "__init__" else [package, *parts])


def _imports(path: Path, module: str) -> set[str]:
    """Every module ``path`` imports, at any depth (lazy and TYPE_CHECKING ones too)."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")[: len(module.split(".")) - node.level + is_package]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    return found


def _graph(root: Path, package: str) -> dict[str, set[str]]:
    files = {_module(p, root, package): p for p in root.rglob("*.py")}
    return {m: {i for i in _imports(p, m) if i in files and i != m} for m, p in files.items()}


def test_the_core_has_no_import_circle() -> None:
    graph = _graph(CORE, "tocd_bench")
    # a module naming its own package (``from tocd_bench.contract import x`` inside it)
    # is the package's __init__ running first, not a circle
    graph = {m: {i for i in deps if not m.startswith(i + ".")} for m, deps in graph.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(n):] + [n]))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_core_imports_no_plugin() -> None:
    for path in CORE.rglob("*.py"):
        plugin = sorted(i for i in _imports(path, _module(path, CORE, "tocd_bench"))
                        if i.startswith("tocd_bench_plugins"))
        assert not plugin, f"{path.relative_to(REPO)} imports {plugin}"


def test_a_plugin_imports_no_other_plugins_internals() -> None:
    """A plugin (a module or a package of ``plugins/<kind>s/``) may import itself and the
    private modules (``_*``) its kind shares, nothing of another plugin."""
    for path in PLUGINS.rglob("*.py"):
        rel = path.relative_to(PLUGINS).parts
        if len(rel) < 2:
            continue
        kind, own = rel[0], Path(rel[1]).stem
        module = _module(path, PLUGINS, "tocd_bench_plugins")
        for name in _imports(path, module):
            parts = name.split(".")
            if parts[0] != "tocd_bench_plugins" or len(parts) < 3:
                continue
            other_kind, other = parts[1], parts[2]
            allowed = other_kind == kind and (other == own or other.startswith("_"))
            assert allowed, f"{path.relative_to(REPO)} imports {name}"
