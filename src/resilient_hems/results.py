"""Writing a results folder so that nothing is lost if a run dies: every file is written to
a temporary name and renamed into place, and the folder records what produced it
(configuration, package and solver versions, a hash of the inputs).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import tempfile
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig, to_toml


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, obj: Any) -> None:
    write_atomic(path, json.dumps(obj, indent=2, sort_keys=False, default=_jsonable) + "\n")


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def write_timeseries(path: Path, ts: pd.DataFrame) -> None:
    write_atomic(path, ts.to_csv(float_format="%.6g"))


def inputs_hash(*arrays: np.ndarray) -> str:
    """SHA-256 of the exogenous inputs, so two runs can be shown to have seen the same data."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


def provenance(cfg: ScenarioConfig, input_hash: str) -> dict[str, Any]:
    """What produced a results folder."""
    return {
        "package": "resilient-hems",
        "package_version": version("resilient-hems"),
        "highspy_version": version("highspy"),
        "pvlib_version": version("pvlib"),
        "numpy_version": version("numpy"),
        "python": platform.python_version(),
        "machine": {"system": platform.system(), "cpu_count": os.cpu_count()},
        "inputs_sha256": input_hash,
    }


def write_run_header(out: Path, cfg: ScenarioConfig, input_hash: str) -> None:
    """config.toml and provenance.json of a results folder."""
    write_atomic(out / "config.toml", to_toml(cfg))
    write_json(out / "provenance.json", provenance(cfg, input_hash))
