"""Rewrite the generated tables of REPRODUCTION.md from the studies' own output, so that
no number in it is typed by hand (issue 18, item 13).

    python scripts/reproduction_tables.py                      # runs hems reproduce and
                                                               # hems sizing (about 1 min)
    python scripts/reproduction_tables.py --resilience DIR     # also the year's table, from
                                                               # a finished hems resilience
                                                               # (its rows, summarised by
                                                               # this tree's rules)
    python scripts/reproduction_tables.py --forecast-error DIR --sensing DIR
                                                               # the studies of issue 19
    python scripts/reproduction_tables.py --check              # exit 1 if the file differs

``--reproduce DIR`` / ``--sizing DIR`` use finished output folders instead of running the
studies. The year of outages (``hems resilience --every-days 7 --out DIR``, about 27 min on
2 cores) is never run by this script: its table is rewritten only from a folder given.
"""

from __future__ import annotations

import argparse
import difflib
import json
import sys
import tempfile
from pathlib import Path

from resilient_hems.config import ScenarioConfig
from resilient_hems.results import write_atomic
from resilient_hems.studies.reproduce import reproduce
from resilient_hems.studies.reproduction_doc import (
    SIZING_CONTROLLERS,
    render_blocks,
    replace_blocks,
)
from resilient_hems.studies.resilience_results import read_windows, size_table
from resilient_hems.studies.sizing import run_sizing

DOCUMENT = Path(__file__).resolve().parents[1] / "REPRODUCTION.md"


def _load(folder: Path | None, name: str) -> dict | None:
    return None if folder is None else json.loads((folder / name).read_text())


def _resilience(folder: Path | None) -> dict | None:
    """A finished year study's summary with its per-size table made again from its stored
    rows by this tree's rules (``resilience_results.size_table``: the rows' metrics are the
    runs', a summary.json the rules of the code that wrote it)."""
    summary = _load(folder, "summary.json")
    if summary is None:
        return None
    study = summary["study"]
    summary["sizes"] = size_table(read_windows(folder / "windows.parquet"),
                                  [s["size"] for s in study["sizes"]], study["controllers"],
                                  study["tolerance_h"])
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reproduce", type=Path, help="a finished hems reproduce folder")
    parser.add_argument("--sizing", type=Path, help="a finished hems sizing folder")
    parser.add_argument("--resilience", type=Path, help="a finished hems resilience folder")
    parser.add_argument("--forecast-error", type=Path,
                        help="a finished hems study forecast-error folder")
    parser.add_argument("--sensing", type=Path, help="a finished hems study sensing folder")
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        repro = _load(args.reproduce, "summary.json")
        if repro is None:
            repro = reproduce(ScenarioConfig(), Path(tmp) / "reproduce")
        sizing = _load(args.sizing, "sizing.json")
        if sizing is None:
            sizing = run_sizing(ScenarioConfig(), Path(tmp) / "sizing",
                                controllers=SIZING_CONTROLLERS)
    blocks = render_blocks(repro, sizing, _resilience(args.resilience),
                           _load(args.forecast_error, "forecast_error.json"),
                           _load(args.sensing, "sensing.json"))
    old = DOCUMENT.read_text()
    new = replace_blocks(old, blocks)
    if args.check:
        diff = list(difflib.unified_diff(old.splitlines(), new.splitlines(), "committed",
                                         "fresh", lineterm=""))
        print("\n".join(diff) or f"{DOCUMENT.name}: the generated tables are current")
        return 1 if diff else 0
    write_atomic(DOCUMENT, new)
    print(f"rewrote {', '.join(sorted(blocks))} in {DOCUMENT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
