"""README.md stays true to the tree and the command line (issue 18): its layout block
names every module and package where it lives, the matplotlib claim holds, and its commands
and controller variants are the ones ``hems`` has."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import typer

from resilient_hems.cli import app
from resilient_hems.control.factory import VARIANTS

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "src" / "resilient_hems"
README = (ROOT / "README.md").read_text()


def _layout() -> dict[str, str]:
    """The layout block's entries: the text of each (head line and its continuation lines)
    by its first word ("config.py,", "weather/", ...)."""
    head = README.index("## Layout")
    start = README.index("```\n", head) + 4
    block = README[start:README.index("```", start)]
    lines = block.splitlines()
    assert lines[0] == "src/resilient_hems/"
    entries: dict[str, str] = {}
    key = ""
    for line in lines[1:]:
        if re.match(r"  \S", line):
            key = line.split()[0]
            entries[key] = line
        else:
            entries[key] += "\n" + line
    return entries


def _names(text: str, name: str) -> bool:
    """Whether ``text`` names ``name`` ("dp.py", "bench/") as a whole word."""
    return re.search(rf"(?<![\w.]){re.escape(name)}(?![\w])", text) is not None


def _modules(folder: Path) -> list[str]:
    """Every module (``x.py``) and package (``x/``) below ``folder``, dunder files aside."""
    found = [p.name for p in folder.rglob("*.py") if not p.name.startswith("__")]
    found += [f"{p.parent.name}/" for p in folder.rglob("*/__init__.py")]
    return sorted(set(found))


def test_the_layout_names_every_module_in_its_package():
    entries = _layout()
    missing = []
    for path in sorted(PACKAGE.iterdir()):
        if path.name.startswith("__") or path.name.endswith(".egg-info"):
            continue
        if path.is_dir() and (path / "__init__.py").exists():
            entry = entries.get(f"{path.name}/")
            if entry is None:
                missing.append(f"{path.name}/")
                continue
            missing += [f"{path.name}/: {m}" for m in _modules(path) if not _names(entry, m)]
        elif path.suffix == ".py" and not any(_names(e.split("  ")[1], path.name)
                                              for e in entries.values()):
            missing.append(path.name)
    assert not missing, f"README's layout block does not name: {missing}"


def test_the_layout_names_no_module_that_does_not_exist():
    real = {p.name for p in PACKAGE.rglob("*.py")}
    named = set(re.findall(r"(?<![\w.])(\w+\.py)\b", "\n".join(_layout().values())))
    assert not named - real, f"README's layout block names missing modules: {named - real}"


def _imports_matplotlib(path: Path) -> bool:
    for node in ast.walk(ast.parse(path.read_text())):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        if any(n.split(".")[0] == "matplotlib" for n in names):
            return True
    return False


def test_matplotlib_is_imported_where_the_layout_says():
    importers = {p for p in PACKAGE.rglob("*.py") if _imports_matplotlib(p)}
    assert importers
    saying = [k for k, text in _layout().items() if "matplotlib" in text]
    assert saying == ["report/"], saying
    assert {p.parent.name for p in importers} == {"report"}, sorted(map(str, importers))


def test_the_commands_table_is_the_command_line():
    group = typer.main.get_command(app)
    commands = {name for name, c in group.commands.items() if not c.hidden}
    table = README[README.index("## Commands"):README.index("## Safe to leave")]
    listed = set(re.findall(r"^\| `hems ([a-z]+)", table, re.M))
    assert listed == commands


def test_the_readme_names_every_controller_variant():
    row = next(line for line in README.splitlines() if line.startswith("| `hems simulate"))
    missing = [name for name in VARIANTS if f"`{name}`" not in row]
    assert not missing, f"README's hems simulate row misses {missing}"
