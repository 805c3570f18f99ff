"""Golden runs: the Irma week with ``baseline`` and ``mpc`` must give, value for value, the
time series and metrics recorded in ``golden_irma.json`` (a change that is meant to move
them rewrites the file with ``python tests/regression/golden.py`` and says why)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from golden import GOLDEN, RUNS, fingerprint

from resilient_hems.config import ScenarioConfig
from resilient_hems.studies.scenario import resolve_scenario, run_scenario


@pytest.fixture(scope="module")
def golden():
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("kind", RUNS)
def test_irma_week_is_unchanged(kind, golden):
    result = run_scenario(resolve_scenario(ScenarioConfig(), kind))
    got, want = fingerprint(result.timeseries, result.metrics), golden[kind]
    assert got["column_order"] == want["column_order"]
    assert got["dtypes"] == want["dtypes"]
    moved = [c for c, h in want["columns"].items() if got["columns"].get(c) != h]
    assert not moved, f"{kind}: these columns changed: {', '.join(moved)}"
    changed = {k: (got["metrics"].get(k), v) for k, v in want["metrics"].items()
               if got["metrics"].get(k) != v}
    assert not changed, f"{kind}: metrics (now, golden) changed: {changed}"
