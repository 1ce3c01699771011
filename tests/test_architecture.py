"""The package's layers (docs/architecture.md): every import points down the layer order or
stays within its layer, and no chain of imports leads back to where it started."""

from __future__ import annotations

import ast
from pathlib import Path

import btfcl

PACKAGE = Path(btfcl.__file__).parent
# lowest first; a module may import from its own layer and the layers before it
LAYERS = ("core", "io", "output", "compute", "synth", "models", "cluster", "glsl", "scene",
          "cli")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(module: str) -> str:
    """The layer of a btfcl module: its sub-package, ``cli`` for the command line, and
    ``core`` for the package itself (it re-exports the core)."""
    parts = module.split(".")
    if len(parts) == 1:
        return "core"
    return parts[1]


def imported_modules(path: Path, modules: set[str]) -> set[str]:
    """The btfcl modules a file imports anywhere in it (function-local imports included);
    ``from package import name`` counts as importing the sub-module ``name`` where there is
    one, else the package."""
    tree = ast.parse(path.read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in modules
                     else node.module for alias in node.names]
        else:
            continue
        found.update(name for name in names if name.split(".")[0] == "btfcl")
    return found


def import_graph() -> dict[str, set[str]]:
    files = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    return {name: imported_modules(path, set(files)) - {name} for name, path in files.items()}


def test_every_module_belongs_to_a_layer():
    assert {layer(m) for m in import_graph()} <= set(LAYERS)


def test_imports_are_absolute():
    """Relative imports would escape the graph above."""
    relative = [f"{path.relative_to(PACKAGE.parent)}:{node.lineno}"
                for path in PACKAGE.rglob("*.py") for node in ast.walk(ast.parse(path.read_text()))
                if isinstance(node, ast.ImportFrom) and node.level > 0]
    assert relative == []


def test_imports_point_down_the_layers():
    upward = [f"{module} ({layer(module)}) imports {target} ({layer(target)})"
              for module, targets in import_graph().items() for target in targets
              if LAYERS.index(layer(target)) > LAYERS.index(layer(module))]
    assert upward == []


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    state: dict[str, int] = {}       # 1: on the current path, 2: finished
    cycles = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if state.get(target) == 1:
                cycles.append(" -> ".join([*path[path.index(target):], target]))
            elif target not in state:
                visit(target, [*path, target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert cycles == []


def test_the_package_root_re_exports_the_core_only():
    assert {layer(m) for m in import_graph()["btfcl"]} == {"core"}
