"""The package's layers point one way: every import of ``transdiff`` code (lazy ones too) goes to the same layer
or one below, and no modules import each other in a circle."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

PACKAGE = REPO / "src" / "transdiff"
#: top to bottom; a module's layer is that of its first name under ``transdiff`` (``models.priors``: models)
LAYERS = (
    ("cli",),
    ("experiment", "demo", "stages", "refine"),
    ("pipeline", "grasp", "inference", "callbacks", "weights"),
    ("models",),
    ("data", "metrics", "geometry", "synth", "report", "visualize", "pictures", "profiling"),
    ("io", "configs", "conf", "pretrained"),
)
RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The ``transdiff`` modules ``path`` imports, anywhere in it."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("transdiff"):
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("transdiff")}
    return found


def _graph() -> dict[str, set[str]]:
    modules = {_module(p): p for p in PACKAGE.rglob("*.py")}
    # ``from transdiff.models import x`` names the package; ``from transdiff.x import y`` may name a module
    return {name: {m for m in _imports(path) if m in modules and m != name} for name, path in modules.items()}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "transdiff"


def test_every_module_has_a_layer():
    unplaced = sorted({_layer(m) for m in _graph()} - set(RANK) - {"transdiff"})
    assert not unplaced, f"add these to LAYERS: {unplaced}"


def test_imports_point_down():
    upward = [
        f"{module} -> {target}"
        for module, targets in _graph().items()
        for target in targets
        if module != "transdiff.__init__" and RANK.get(_layer(target), 99) < RANK.get(_layer(module), 0)
    ]
    assert not upward, "imports that point up:\n" + "\n".join(sorted(upward))


def test_no_import_circles():
    graph = _graph()
    circles, done = [], set()

    def visit(node: str, path: list[str]) -> None:
        for target in sorted(graph[node]):
            if target in path:
                circles.append(" -> ".join([*path[path.index(target) :], target]))
            elif target not in done:
                visit(target, [*path, target])
        done.add(node)

    for module in sorted(graph):
        if module not in done:
            visit(module, [module])
    assert not circles, "import circles:\n" + "\n".join(sorted(set(circles)))
