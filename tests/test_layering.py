"""The package's imports point down its layers, and no modules import each other in a cycle.

Every ``import`` of a ``torchplan`` module counts, at module level or inside a function (a lazy import
that points up is still an upward dependency).  Layers, bottom to top (a module may import its own layer
and the ones below):
"""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torchplan"

LAYERS = [
    ("torchplan._version", "torchplan.validation", "torchplan.atomic", "torchplan.defaults"),
    ("torchplan.systems",),
    ("torchplan.basis",),
    ("torchplan.integrate",),
    ("torchplan.jacobian",),
    ("torchplan.linalg", "torchplan.result", "torchplan.result_io", "torchplan.result_join",
     "torchplan.sensitivity", "torchplan.adjoint"),
    ("torchplan.tasks",),
    ("torchplan.constraints",),
    ("torchplan.planner",),
    ("torchplan.metrics",),
    ("torchplan.ship",),
    ("torchplan.studies",),
    ("torchplan.cli", "torchplan.testing"),
    ("torchplan", "torchplan.__main__"),  # the public API may import anything
]
__doc__ += "\n".join("  " + ", ".join(layer) for layer in LAYERS)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str) -> int:
    best, level = -1, None
    for k, layer in enumerate(LAYERS):
        for prefix in layer:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, level = len(prefix), k
    if level is None:
        raise AssertionError(f"{module}: not in any layer of tests/test_layering.py; add it to LAYERS")
    return level


def imports_of(path: Path) -> set[str]:
    """The torchplan modules that ``path`` imports (``from a import b`` counts ``a.b`` when it is a module)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "torchplan"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "torchplan":
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                is_module = (PACKAGE.parent / Path(*sub.split("."))).with_suffix(".py").exists() or \
                    (PACKAGE.parent / Path(*sub.split(".")) / "__init__.py").exists()
                found.add(sub if is_module else target)
    found.discard(name)
    return found


GRAPH = {module_name(p): imports_of(p) for p in sorted(PACKAGE.rglob("*.py"))}


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_imports_point_down(module):
    up = sorted(m for m in GRAPH[module] if layer_of(m) > layer_of(module))
    assert not up, f"{module} (layer {layer_of(module)}) imports upward: {up}"


def test_no_import_cycles():
    """Depth-first search for a cycle over the module import graph (packages included as nodes)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(GRAPH.get(m, ())):
            if n not in GRAPH:
                continue
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(n):] + [n]))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_every_module_is_layered():
    assert {layer_of(m) for m in GRAPH}  # raises for a module outside LAYERS
