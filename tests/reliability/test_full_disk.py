"""A disk that fills up (or is over quota, or read-only) while a study writes its results:
one line naming the path and the cause, exit code 2, no traceback, nothing half-written
under a final name; the same command rerun once there is space resumes.

The disk is filled for real where a small tmpfs can be mounted (root in a sandbox or CI),
and otherwise by a write that fails with ENOSPC part-way, as a full disk makes it."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from resilient_hems import results
from resilient_hems.cli import app
from resilient_hems.cli.common import user_errors
from resilient_hems.results import OutputError, write_atomic

runner = CliRunner()

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="finds a file's name through /proc/self/fd")


@pytest.fixture()
def one_day(tmp_path: Path) -> Path:
    path = tmp_path / "day.toml"
    path.write_text("[simulation]\ndays = 1.0\n")
    return path


def _errors(res) -> list[str]:
    return [line for line in res.output.splitlines() if "error:" in line]


def _assert_one_line(res, *needles: str) -> str:
    """Exit 2, one "error:" line holding every needle, no traceback; the line."""
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output, res.output
    lines = _errors(res)
    assert len(lines) == 1, res.output
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


# --- the message --------------------------------------------------------------------------

@pytest.mark.parametrize(("code", "cause", "hint"), [
    (errno.ENOSPC, "No space left on device", "free space and rerun the same command"),
    (errno.EDQUOT, "Disk quota exceeded", "raise the quota and rerun the same command"),
    (errno.EFBIG, "File too large", "ulimit -f"),
    (errno.EROFS, "Read-only file system", "choose another folder"),
])
def test_a_destination_that_cannot_take_the_results_is_one_line(code, cause, hint):
    # pyarrow's own text of a full disk; the message uses the system's
    err = OSError(code, f"Error writing bytes to file. Detail: [errno {code}] {cause}")
    failure = results.write_failure(err, Path("out/summary.json"))
    assert isinstance(failure, OutputError)
    assert str(failure).startswith(f"cannot write out/summary.json: {cause} (")
    assert hint in str(failure) and "Detail" not in str(failure)
    assert "\n" not in str(failure)
    assert str(results.write_failure(err, None)).startswith(f"cannot write the results: {cause}")


@pytest.mark.parametrize("code", [errno.EIO, errno.EACCES, errno.ENOENT, None])
def test_other_errors_are_left_as_they_are(code):
    """EIO is a failing device or a lost mount, not a full disk: its traceback stays."""
    err = OSError("no errno") if code is None else OSError(code, os.strerror(code))
    assert results.write_failure(err, "x") is None
    with pytest.raises(OSError) as caught, results.writing("x"):
        raise err
    assert caught.value is err


def _full_after(monkeypatch, name: str, room: int) -> list[str]:
    """Make every write of a file whose final name is ``name`` (a temporary of
    ``write_atomic``) fail with ENOSPC after ``room`` characters, as a full disk does; the
    temporary names written to."""
    real, hit = os.fdopen, []

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            self.fh.write(data[:room])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.__exit__(*exc)

        def __getattr__(self, attr):
            return getattr(self.fh, attr)

    def fdopen(fd, *args, **kwargs):
        fh = real(fd, *args, **kwargs)
        target = os.readlink(f"/proc/self/fd/{fd}")
        if Path(target).name.startswith(f".{name}."):
            hit.append(target)
            return Full(fh)
        return fh

    monkeypatch.setattr(os, "fdopen", fdopen)
    return hit


@linux_only
def test_write_atomic_on_a_full_disk_names_the_file_and_leaves_nothing(tmp_path, monkeypatch):
    target = tmp_path / "a.csv"
    target.write_text("old\n")
    hit = _full_after(monkeypatch, "a.csv", 10)
    with pytest.raises(OutputError, match=f"cannot write {target}: No space left on device"):
        write_atomic(target, "x" * 1000)
    assert hit and not Path(hit[0]).exists()  # the temporary is removed: its space freed
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]


def test_an_error_naming_no_file_is_reported_naming_the_results_folder(tmp_path, capsys):
    """pyarrow's and matplotlib's errors of a full disk name no file."""
    out = tmp_path / "res"
    with pytest.raises(typer.Exit) as caught, user_errors(out):
        raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] ...")
    assert caught.value.exit_code == 2
    err = capsys.readouterr().err
    assert err == (f"error: cannot write {out}: No space left on device (free space and rerun "
                   "the same command to resume)\n")
    with pytest.raises(OSError), user_errors(out):  # not a full disk: left as it is
        raise OSError(errno.EIO, os.strerror(errno.EIO))


# --- hems reproduce -----------------------------------------------------------------------

def _reproduce(cfg: Path, out: Path):
    return runner.invoke(app, ["reproduce", "--config", str(cfg), "--out", str(out),
                               "--workers", "1"])


@linux_only
def test_reproduce_on_a_full_disk_stops_in_one_line_and_resumes(tmp_path, one_day,
                                                                monkeypatch):
    """The disk fills while the second run's series is written: the first run is kept
    and reused by the rerun, the second is written again from scratch."""
    out = tmp_path / "rep"
    with monkeypatch.context() as m:
        hit = _full_after(m, "timeseries_mpc.csv", 4000)
        res = _reproduce(one_day, out)
    assert hit
    _assert_one_line(res, f"cannot write {out / 'timeseries_mpc.csv'}: No space left on "
                          "device (free space and rerun the same command to resume)")
    assert (out / "metrics_baseline.json").exists()
    assert not (out / "timeseries_mpc.csv").exists() and not (out / "summary.json").exists()
    assert not list(out.glob(".*.tmp"))

    res = _reproduce(one_day, out)
    assert res.exit_code == 0, res.output
    assert "baseline: reused" in res.output and "mpc: reused" not in res.output
    assert (out / "summary.json").exists() and (out / "timeseries_mpc.csv").exists()


def _mount_tmpfs(where: Path, size: str) -> None:
    where.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")


@pytest.fixture()
def small_disk(tmp_path: Path):
    """A real 2 MiB file system (tmpfs), unmounted after the test."""
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "2m")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def _leave_free(disk: Path, room: int) -> Path:
    """Fill ``disk`` with a ballast file so that about ``room`` bytes stay free; the
    ballast, to delete for freeing the space."""
    st = os.statvfs(disk)
    ballast = disk / "ballast"
    ballast.write_bytes(b"\0" * (st.f_bavail * st.f_frsize - room))
    return ballast


def test_reproduce_on_a_really_full_disk_stops_in_one_line_and_resumes(small_disk, one_day):
    out = small_disk / "rep"
    # room for the header, the inputs and the first run (config 16, inputs 20, its series
    # 32 and metrics 16 KiB in 4 KiB pages: 84 KiB), not for the second run's series (32)
    ballast = _leave_free(small_disk, 100 << 10)
    res = _reproduce(one_day, out)
    line = _assert_one_line(res, "No space left on device", "rerun the same command")
    assert f"cannot write {out}" in line
    assert not list(out.glob(".*.tmp")) and not (out / "summary.json").exists()
    finished = sorted(p.name[len("metrics_"):-len(".json")] for p in out.glob("metrics_*.json"))
    assert "baseline" in finished

    ballast.unlink()
    res = _reproduce(one_day, out)
    assert res.exit_code == 0, res.output
    for name in finished:
        assert f"{name}: reused" in res.output
    assert (out / "summary.json").exists()


# --- hems resilience ----------------------------------------------------------------------

RESILIENCE = ["resilience", "--sizes", "A", "--every-days", "120", "--days", "1",
              "--batch", "1"]
"""8 tasks: windows from days 1, 121, 241 and 361 of 2017, both controllers; a part a row."""


def test_resilience_on_a_full_disk_stops_in_one_line_and_resumes(tmp_path, monkeypatch):
    """The rows are written by the study's own process (the Dask client): the Parquet
    writer's OSError, which names no file, reaches the command unwrapped. The part written
    before the disk filled is kept and reused."""
    import pyarrow.parquet as pq

    out = tmp_path / "res"
    args = [*RESILIENCE, "--out", str(out), "--workers", "1"]
    real, calls = pq.write_table, []

    def fills_after_one_part(table, where, *a, **k):
        calls.append(where)
        if len(calls) > 1:  # what pyarrow raises on a full disk (it leaves no file)
            raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] "
                                        "No space left on device")
        return real(table, where, *a, **k)

    with monkeypatch.context() as m:
        m.setattr(pq, "write_table", fills_after_one_part)
        res = runner.invoke(app, args)
    assert len(calls) > 1, res.output
    # the part the store was writing is named (the Parquet writer's error names none)
    _assert_one_line(res, f"cannot write {out / 'windows.parquet'}/part-",
                     "No space left on device (free space and rerun the same command to "
                     "resume)")
    assert len(list((out / "windows.parquet").glob("part-*.parquet"))) == 1

    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "7 task(s) run, 1 found done" in " ".join(res.output.split())


def test_resilience_on_a_really_full_disk_stops_in_one_line_and_resumes(small_disk):
    out = small_disk / "res"
    args = [*RESILIENCE, "--out", str(out), "--workers", "0"]
    ballast = _leave_free(small_disk, 48 << 10)
    res = runner.invoke(app, args)
    _assert_one_line(res, f"cannot write {out}", "No space left on device",
                     "rerun the same command")
    parts = len(list((out / "windows.parquet").glob("part-*.parquet")))

    ballast.unlink()
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert f"{8 - parts} task(s) run, {parts} found done" in " ".join(res.output.split())
