"""The import graph: data flow one way (weather -> models -> exogenous -> forecasts and
estimators -> control -> sim -> metrics -> reports -> studies -> interfaces), no package
importing one above it, and no import cycle between modules, counting imports inside
functions (a lazy import closes a cycle as surely as one at the top); inside the DP's
package, one way too."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "src" / "resilient_hems"

LAYERS = [
    {"config", "config_fields", "messages", "food_safety", "userfiles", "native", "interrupts"},
    {"models", "weather", "fault_streams", "systems"},
    {"exogenous"},
    {"forecast", "estimate"},
    {"control"},
    {"sim"},
    {"metrics"},
    {"results", "report"},
    {"studies"},
    {"service"},
    {"cli"},
]
"""Bottom to top: a unit may import its own layer's units and those below."""

RANK = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Modules of the package imported by ``path``, anywhere in it (inside functions too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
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
    upward = [m for m in _imports(MODULES[module]) if RANK.get(_unit(m), 0) > here]
    assert not upward, f"{module} (layer {here}) imports from above: {upward}"


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """An import cycle of ``graph`` (module -> the modules it imports), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> list[str] | None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return [*path[path.index(n):], n]
            if n not in state and (cycle := visit(n, [*path, n])):
                return cycle
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m, [m])):
            return cycle
    return None


GRAPH = {m: {i for i in _imports(p) if i in MODULES} for m, p in MODULES.items()}


def test_no_import_cycle():
    cycle = _cycle(GRAPH)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


DP = "resilient_hems.control.mpc.dp"
DP_ORDER = ["grid", "kernels", "passes", "solver"]
"""The DP package's modules, bottom to top: each imports only those before it."""


def test_the_dp_package_imports_one_way():
    inside = {m for m in MODULES if m.startswith(f"{DP}.")}
    assert inside == {f"{DP}.{name}" for name in DP_ORDER}
    for i, name in enumerate(DP_ORDER):
        allowed = {f"{DP}.{below}" for below in DP_ORDER[:i]}
        assert GRAPH[f"{DP}.{name}"] & (inside | {DP}) <= allowed, name


def test_the_checker_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from resilient_hems.sim.plant import Command\n")
    assert _imports(bad) == {"resilient_hems.sim.plant"}
    assert RANK["sim"] > RANK["control"]


def test_the_checker_sees_a_cycle_closed_by_a_lazy_import(tmp_path):
    """The DP's old circle: two modules at the top, the third back inside a function."""
    code = {"a": "from resilient_hems.b import x\n",
            "b": "import resilient_hems.c\n",
            "c": "def f():\n    from resilient_hems.a import y\n    return y\n"}
    graph = {}
    for name, text in code.items():
        (tmp_path / f"{name}.py").write_text(text)
        graph[f"resilient_hems.{name}"] = _imports(tmp_path / f"{name}.py")
    assert _cycle(graph) == ["resilient_hems.a", "resilient_hems.b", "resilient_hems.c",
                             "resilient_hems.a"]
    graph["resilient_hems.c"] = set()
    assert _cycle(graph) is None
