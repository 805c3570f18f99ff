"""Fingerprints of a closed-loop run for the golden-run regression test: one SHA-256 per
time-series column (every value at full float64 precision, the index included) and the
metrics, both without the wall-clock solve times, which differ from run to run.

``python tests/regression/golden.py`` rewrites ``golden_irma.json``; do that only for a
change that is meant to move results, and say why in the commit message.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

GOLDEN = Path(__file__).with_name("golden_irma.json")
RUNS = ("baseline", "mpc")
TIMING = "solve_time_s"


def column_digests(ts: pd.DataFrame) -> dict[str, str]:
    """SHA-256 of the index and of each column (except the solve times)."""
    out = {"index": hashlib.sha256(ts.index.astype("int64").to_numpy().tobytes()).hexdigest()}
    for name in ts.columns:
        if name == TIMING:
            continue
        col = ts[name]
        if pd.api.types.is_numeric_dtype(col):
            data = np.ascontiguousarray(col.to_numpy(dtype=float)).tobytes()
        else:
            data = "\x1f".join(col.astype(str)).encode()
        out[name] = hashlib.sha256(data).hexdigest()
    return out


def flat_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """Metrics with nested groups joined by "_", without the solve times."""
    flat: dict[str, Any] = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            flat.update({f"{key}_{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    return {k: v for k, v in flat.items() if not k.startswith(TIMING)}


def fingerprint(ts: pd.DataFrame, metrics: dict[str, Any]) -> dict[str, Any]:
    return {"column_order": [str(c) for c in ts.columns],
            "dtypes": {str(c): str(t) for c, t in ts.dtypes.items()},
            "columns": column_digests(ts), "metrics": flat_metrics(metrics)}


if __name__ == "__main__":
    from resilient_hems.config import ScenarioConfig
    from resilient_hems.studies.scenario import resolve_scenario, run_scenario

    cfg = ScenarioConfig()
    golden = {}
    for kind in RUNS:
        result = run_scenario(resolve_scenario(cfg, kind))
        golden[kind] = fingerprint(result.timeseries, result.metrics)
    GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")
