"""The import graph: data flow one way (weather -> models -> exogenous -> forecasts ->
control -> sim -> metrics -> reports -> studies -> interfaces), no package importing one
above it, and no import cycle between modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "src" / "resilient_hems"

LAYERS = [
    {"config", "config_fields", "messages", "food_safety"},
    {"models", "weather", "fault_streams", "systems"},
    {"exogenous"},
    {"forecast"},
    {"control"},
    {"sim"},
    {"metrics"},
    {"results", "report"},
    {"studies"},
    {"cli"},
]
"""Bottom to top: a unit may import its own layer's units and those below."""

RANK = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, top_level_only: bool) -> set[str]:
    """Modules of the package imported by ``path`` (with ``top_level_only``: at import time,
    not inside functions)."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # "from package import module" imports the module, not only the package
            base = PACKAGE.parent / node.module.replace(".", "/")
            subs = {f"{node.module}.{a.name}" for a in node.names
                    if (base / f"{a.name}.py").exists() or (base / a.name).is_dir()}
            found |= subs or {node.module}
    return {m for m in found if m.split(".")[0] == "resilient_hems"}


def _unit(module: str) -> str:
    return module.split(".")[1] if "." in module else ""


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_unit_has_a_layer():
    units = {_unit(m) for m in MODULES} - {""}
    assert units <= set(RANK), f"units without a layer: {sorted(units - set(RANK))}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_import_goes_up(module):
    here = RANK.get(_unit(module), 0)
    upward = [m for m in _imports(MODULES[module], top_level_only=False)
              if RANK.get(_unit(m), 0) > here]
    assert not upward, f"{module} (layer {here}) imports from above: {upward}"


def test_no_import_cycle():
    graph = {m: {i for i in _imports(p, top_level_only=True) if i in MODULES}
             for m, p in MODULES.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = [*path[path.index(n):], n] if n in path else [m, n]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n, [*path, n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def test_the_checker_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from resilient_hems.sim.plant import Command\n")
    assert _imports(bad, top_level_only=False) == {"resilient_hems.sim.plant"}
    assert RANK["sim"] > RANK["control"]
