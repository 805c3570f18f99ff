"""Writing a results folder so that nothing is lost if a run dies: every file is written to
a temporary name and renamed into place (with the permissions of a normally created file),
and the folder records what produced it (configuration, package and solver versions, a
hash of the inputs) and a SHA-256 of every file it holds, so that only what verifies is
reused. A destination is checked before the work starts (:func:`prepare_output_dir`,
:func:`check_output_file`).

A destination that cannot take the results while they are written (the disk is full, the
quota spent, the file too large, the file system read-only: :data:`WRITE_FAILURES`) ends the
run with :class:`OutputError` naming the path, the cause and what to do; a rerun after that
resumes (each file is complete or absent). An input/output error (EIO) is left as it is: it
is a failing device or a lost network mount, not a full or refused destination, and its
traceback says where it happened to whoever repairs it.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import platform
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig, to_toml

_UMASK = os.umask(0)
os.umask(_UMASK)
FILE_MODE = 0o666 & ~_UMASK
"""What open() would give a new file; mkstemp's own 0600 would hide results from others."""


class OutputError(ValueError):
    """A destination the results cannot be written to; the message says why."""


_RESUME = "and rerun the same command to resume"
WRITE_FAILURES: dict[int, str] = {
    errno.ENOSPC: f"free space {_RESUME}",
    errno.EDQUOT: f"free space or raise the quota {_RESUME}",
    errno.EFBIG: f"raise the file-size limit (ulimit -f) or move the folder to another file "
                 f"system {_RESUME}",
    errno.EROFS: f"make the file system writable {_RESUME}, or choose another folder",
}
"""The errors (errno) of a destination that cannot take the results, and what to do."""


def write_failure(err: OSError, path: Path | str | bytes | None) -> OutputError | None:
    """``err`` as a one-line OutputError naming ``path`` (or the results, if None) if it is
    one of :data:`WRITE_FAILURES`, else None: "cannot write PATH: No space left on device
    (free space and rerun the same command to resume)"."""
    hint = WRITE_FAILURES.get(err.errno) if isinstance(err.errno, int) else None
    if hint is None:
        return None
    where = ("the results" if path is None else
             os.fsdecode(path) if isinstance(path, bytes) else str(path))
    return OutputError(f"cannot write {where}: {os.strerror(err.errno)} ({hint})")


@contextmanager
def writing(path: Path | str) -> Iterator[None]:
    """Raise a full, over-quota or read-only destination met inside (:func:`write_failure`)
    as OutputError naming ``path``; any other error as it is."""
    try:
        yield
    except OSError as err:
        failure = write_failure(err, path)
        if failure is None:
            raise
        raise failure from err


def _dangling_link(path: Path) -> str | None:
    """What is wrong if ``path`` or a folder above it is a symbolic link that leads nowhere
    (its target is missing, or it loops), else None."""
    for part in (*reversed(path.parents), path):
        try:
            if not part.is_symlink():
                continue
            part.stat()
        except OSError as err:
            if err.errno not in (errno.ENOENT, errno.ENOTDIR, errno.ELOOP):
                return None  # not a dangling link: left to the checks that follow
            why = "which leads back to itself" if err.errno == errno.ELOOP else (
                "which does not exist")
            return f"{part} is a symbolic link to {os.readlink(part)}, {why}"
    return None


def prepare_output_dir(path: Path) -> Path:
    """``path`` as an existing, writable folder (created if missing), or OutputError."""
    path = Path(path)
    dangling = _dangling_link(path)
    if dangling is not None:
        raise OutputError(f"--out {path}: {dangling}")
    if path.exists() and not path.is_dir():
        raise OutputError(f"--out {path}: is a file, not a folder; choose another path")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-test."):
            pass
    except (NotADirectoryError, FileExistsError):
        raise OutputError(f"--out {path}: a part of the path is a file, not a folder") from None
    except OSError as err:
        raise OutputError(f"--out {path}: cannot write there ({err.strerror})") from None
    return path


def check_output_file(path: Path) -> Path:
    """``path`` as a file that can be written (its folder is created), or OutputError."""
    path = Path(path)
    dangling = _dangling_link(path)
    if dangling is not None:
        raise OutputError(f"{path}: {dangling}")
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; give a file name")
    try:
        prepare_output_dir(path.parent)
    except OutputError:
        raise OutputError(f"{path}: cannot be written: {path.parent} is not a writable "
                          "folder") from None
    return path


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename; a
    destination that cannot take it raises OutputError naming ``path`` (:func:`writing`),
    and leaves no temporary file behind."""
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        mode = "wb" if isinstance(data, bytes) else "w"
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            os.fchmod(fd, FILE_MODE)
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


def record_files(out: Path) -> None:
    """Add the SHA-256 of every file of the folder to its provenance.json."""
    prov_path = out / "provenance.json"
    prov = json.loads(prov_path.read_text())
    prov["files_sha256"] = {p.name: file_sha256(p) for p in sorted(out.iterdir())
                            if p.is_file() and not p.name.startswith(".")
                            and p.name != prov_path.name}
    write_json(prov_path, prov)
