"""REPRODUCTION.md's generated tables are what the studies print today (issue 18, item 13):
the cheap ones (``hems reproduce``, ``hems sizing``) are rerun and compared; the year of
outages (27 min) is not, its block is only checked to be the documented study's."""

from __future__ import annotations

import difflib
from pathlib import Path

import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.studies.reproduce import reproduce
from resilient_hems.studies.reproduction_doc import (
    SIZING_CONTROLLERS,
    DocumentError,
    read_blocks,
    render_blocks,
    replace_blocks,
)
from resilient_hems.studies.sizing import run_sizing

DOCUMENT = Path(__file__).resolve().parents[2] / "REPRODUCTION.md"
REGENERATE = "python scripts/reproduction_tables.py"


def _same(committed: str, fresh: str, name: str) -> None:
    diff = "\n".join(difflib.unified_diff(committed.splitlines(), fresh.splitlines(),
                                          "REPRODUCTION.md", "fresh run", lineterm=""))
    assert committed == fresh, f"the {name} table is stale; run `{REGENERATE}`:\n{diff}"


def test_a_block_is_replaced_in_place_and_an_unknown_one_is_refused():
    text = ("before\n<!-- generated: t (hems x) -->\n| old |\n<!-- end generated: t -->\n"
            "after\n")
    new = replace_blocks(text, {"t": "| new |\n"})
    assert new == text.replace("| old |", "| new |")
    assert read_blocks(new) == {"t": "| new |\n"}
    with pytest.raises(DocumentError, match="no generated block named"):
        replace_blocks(text, {"nope": "x"})


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("doc")
    cfg = ScenarioConfig()
    return render_blocks(reproduce(cfg, out / "reproduce", workers=2),
                         run_sizing(cfg, out / "sizing", workers=2,
                                    controllers=SIZING_CONTROLLERS))


@pytest.mark.parametrize("name", ["reproduce", "food", "sizing", "shed_charging"])
def test_the_committed_table_is_what_the_study_gives_today(fresh, name):
    committed = read_blocks(DOCUMENT.read_text())
    assert name in committed, f"REPRODUCTION.md has no generated block {name!r}"
    _same(committed[name], fresh[name], name)


def test_the_year_table_is_of_the_documented_study():
    body = read_blocks(DOCUMENT.read_text())["resilience"]
    assert body.startswith("53 outages of 7 days, one starting every 7 days from 2017-01-01")
    assert body.count("\n| ") == 13  # header and 12 rows: sizes A-F, both controllers
