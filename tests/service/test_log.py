"""The service's log: the records of a run read back as the in-memory sink gives them, one row
per step in time order across restarts, missed steps that the metrics count as not served,
nothing lost to a kill -9, and a file that is no log refused in one line."""

from __future__ import annotations

import datetime as dt
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import resilient_hems
from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import make_controller
from resilient_hems.exogenous import build_exogenous
from resilient_hems.metrics import fridge_needs, run_metrics
from resilient_hems.service.log import (
    FILENAME,
    MISSED_ERROR,
    MISSED_RECORD,
    SCHEMA_VERSION,
    ServiceLog,
    ServiceLogError,
)
from resilient_hems.sim.loop import run_closed_loop
from resilient_hems.sim.record import DTYPES, SIM_ONLY, Col, FrameSink, check_schema
from resilient_hems.studies.scenario import resolve_scenario

TZ = dt.timezone(dt.timedelta(hours=-5))  # a scenario's fixed offset (weather.reading)
START = pd.Timestamp("2017-09-11T00:00:00-05:00")
STEP = pd.Timedelta(seconds=600)


def _time(i: int) -> pd.Timestamp:
    return START + i * STEP


def _record(i: int) -> tuple:
    """A record of the schema's types whose values say which step it is."""
    return tuple(float(i) + 0.5 if DTYPES[c] == "float64" else i if DTYPES[c] == "int64"
                 else f"step {i}" for c in Col)


def _sink_frame(times, records) -> pd.DataFrame:
    sink = FrameSink()
    for t, r in zip(times, records, strict=True):
        sink.append(t, r)
    return sink.frame()


def test_a_closed_loop_run_reads_back_as_the_frame_sink_gives_it(tmp_path):
    """A simulated run into the log (the loop closes its sink; the frame reads the file
    after) is FrameSink's frame, dtypes and index included, with the same metrics."""
    cfg = ScenarioConfig().updated(simulation={"days": 0.25})
    scenario = resolve_scenario(cfg, "baseline")
    exo = build_exogenous(scenario.config)
    expected = run_closed_loop(scenario.config, make_controller(scenario.run), exo)
    log = ServiceLog(tmp_path)
    got = run_closed_loop(scenario.config, make_controller(scenario.run), exo, sink=log)
    pd.testing.assert_frame_equal(got, expected)
    pd.testing.assert_frame_equal(ServiceLog(tmp_path).frame(), expected)
    fr = cfg.fridge
    assert run_metrics(got, 600, fr.t_low_c, fr.t_high_c) == run_metrics(
        expected, 600, fr.t_low_c, fr.t_high_c)


def test_nan_inf_none_and_unicode_read_back_as_the_frame_sink_gives_them(tmp_path):
    records = [list(_record(i)) for i in range(3)]
    names = [c.value for c in Col]
    records[0][names.index(Col.OBJECTIVE)] = float("nan")
    records[1][names.index(Col.OBJECTIVE)] = float("inf")
    records[1][names.index(Col.SOLVE_GAP)] = np.float64(-1e300)
    records[2][names.index(Col.SOLVE_STATUS)] = None
    records[2][names.index(Col.STEP_ERROR)] = "décide: ValueError: ünïcode"
    records[2][names.index(Col.CMD_U_FR)] = np.int64(1)
    records = [tuple(r) for r in records]
    times = [_time(i) for i in range(3)]
    with ServiceLog(tmp_path) as log:
        for t, r in zip(times, records, strict=True):
            log.append(t, r)
        pd.testing.assert_frame_equal(log.frame(), _sink_frame(times, records))


def test_an_empty_log_reads_as_an_empty_run(tmp_path):
    log = ServiceLog(tmp_path / "new" / "folder")
    assert (tmp_path / "new" / "folder" / FILENAME).is_file()
    assert log.last_time() is None
    pd.testing.assert_frame_equal(log.frame(), FrameSink().frame())
    assert log.events().empty and log.last_plan() is None


def test_a_reopened_log_continues_after_its_last_step(tmp_path):
    with ServiceLog(tmp_path) as log:
        for i in range(3):
            log.append(_time(i), _record(i))
    log = ServiceLog(tmp_path)
    assert log.last_time() == _time(2)
    assert log.last_time().tz == TZ
    log.append(_time(3), _record(3))
    frame = log.frame()
    assert list(frame.index) == [_time(i) for i in range(4)]
    assert frame.index.is_unique


def test_a_step_already_logged_or_before_the_last_is_refused(tmp_path):
    log = ServiceLog(tmp_path)
    log.append(_time(0), _record(0))
    log.append(_time(2), _record(2))
    with pytest.raises(ServiceLogError, match="in the log already"):
        log.append(_time(2), _record(2))
    with pytest.raises(ServiceLogError, match="in the log already"):
        log.append_missed([_time(0)])
    with pytest.raises(ServiceLogError, match="before the log's last step"):
        log.append(_time(1), _record(1))
    # the same instant in another offset is the same step
    with pytest.raises(ServiceLogError, match="in the log already"):
        log.append(_time(2).tz_convert("UTC"), _record(2))
    with pytest.raises(ServiceLogError, match="no UTC offset"):
        log.append(_time(3).tz_localize(None), _record(3))
    assert list(log.frame().index) == [_time(0), _time(2)]


def test_a_malformed_record_is_refused_naming_its_column(tmp_path):
    log = ServiceLog(tmp_path)
    bad = list(_record(0))
    bad[[c.value for c in Col].index(Col.CMD_U_S)] = 0.5
    with pytest.raises(ValueError, match="cmd_u_s"):
        log.append(_time(0), tuple(bad))
    with pytest.raises(ValueError, match="values"):
        log.append(_time(0), _record(0)[:-1])
    assert log.last_time() is None


def test_missed_steps_are_rows_that_the_metrics_count_as_not_served(tmp_path):
    log = ServiceLog(tmp_path)
    log.append(_time(0), _record(0))
    log.append_missed([_time(1), _time(2)])
    log.append(_time(3), _record(3))
    frame = log.frame()
    assert list(frame.index) == [_time(i) for i in range(4)]
    missed = frame[Col.STEP_ERROR.value] == MISSED_ERROR
    assert list(missed) == [False, True, True, False]
    pd.testing.assert_frame_equal(frame[~missed], _sink_frame(
        [_time(0), _time(3)], [_record(0), _record(3)]))
    gap = frame[missed]
    assert gap.dtypes.equals(frame.dtypes)
    needed, not_served = fridge_needs(gap, t_high_c=4.0)
    assert needed.all() and not_served.all()
    assert (gap[Col.PLANT_FRIDGE_POWER_AVAILABLE.value] == -1).all()
    assert gap[Col.T_FR_NEXT_C.value].isna().all()
    # a missed step is not a step the metrics can score as if it ran: they refuse it
    with pytest.raises(ValueError, match="non-finite"):
        check_schema(frame)
    with sqlite3.connect(log.path) as db:
        statuses = [r[0] for r in db.execute("SELECT status FROM steps ORDER BY time")]
        stored = db.execute("SELECT t_fr_c, cmd_u_fr FROM steps WHERE status = 'missed'")
        assert statuses == ["ran", "missed", "missed", "ran"]
        assert stored.fetchall() == [(None, None), (None, None)]



def _truth(i: int) -> dict[str, float | int]:
    """Simulation-only values that say which step they are the truth of."""
    return {c.value: (i + 100 if DTYPES[c] == "int64" else i + 100.25) for c in SIM_ONLY}


def _with_truth(record: tuple, truth: dict[str, float | int]) -> tuple:
    return tuple(truth.get(c.value, v) for c, v in zip(Col, record, strict=True))


def test_a_steps_truth_completes_its_simulation_only_columns_and_nothing_else(tmp_path):
    """A house's truth arrives after the step's row: it fills the simulation-only columns
    (a ran step's, and a missed one's, which the house ran on its own), leaves every other
    column as it was, and a step the log does not hold is no step (False)."""
    nan = float("nan")
    unknown = _with_truth(_record(0), {c.value: -1 if DTYPES[c] == "int64" else nan
                                       for c in SIM_ONLY})
    log = ServiceLog(tmp_path)
    log.append(_time(0), unknown)
    log.append_missed([_time(1), _time(2)])
    assert log.complete(_time(0), _truth(0))
    assert log.complete(_time(1).tz_convert("UTC"), _truth(1))  # any offset, one instant
    assert not log.complete(_time(5), _truth(5))
    assert log.complete(_time(0), {})  # nothing to fill, but the step is there
    assert log.complete_many([(_time(2), {}), (_time(7), _truth(7))]) == [True, False]
    frame = log.frame()
    missed = MISSED_RECORD
    pd.testing.assert_frame_equal(frame, _sink_frame(
        [_time(i) for i in range(3)],
        [_with_truth(unknown, _truth(0)), _with_truth(missed, _truth(1)), missed]))


def test_a_truth_with_a_column_that_is_not_simulation_only_is_refused_whole(tmp_path):
    log = ServiceLog(tmp_path)
    log.append(_time(0), _record(0))
    with pytest.raises(ValueError, match="cmd_u_fr"):
        log.complete(_time(0), {Col.T_FR_C.value: 9.0, Col.CMD_U_FR.value: 0})
    with pytest.raises(ValueError, match="plant_fridge_on"):
        log.complete(_time(0), {Col.T_FR_C.value: 9.0, Col.PLANT_FRIDGE_ON.value: 0.5})
    with pytest.raises(ValueError, match="cmd_u_s"):  # one bad truth: none written
        log.complete_many([(_time(0), _truth(0)), (_time(0), {Col.CMD_U_S.value: 1})])
    pd.testing.assert_frame_equal(log.frame(), _sink_frame([_time(0)], [_record(0)]))

def test_missed_steps_are_all_or_none(tmp_path):
    log = ServiceLog(tmp_path)
    log.append(_time(1), _record(1))
    with pytest.raises(ServiceLogError, match="before the log's last step"):
        log.append_missed([_time(2), _time(3), _time(0)])
    assert log.last_time() == _time(1)


def test_events_plan_and_state_survive_a_reopen(tmp_path):
    with ServiceLog(tmp_path) as log:
        log.event(_time(0), "rejected", "hems/house/house/state: not a JSON object")
        log.event(_time(1), "reconnect", "broker back")
        log.save_plan(_time(0), {"u_fr": np.array([1, 0]), "e_wh": [1.5, float("nan")]})
        log.save_plan(_time(1), {"u_fr": np.array([0, 1]), "e_wh": [2.5, 3.0]})
        log.state_set("mode", {"storm_watch": True, "since": _time(0)})
    log = ServiceLog(tmp_path)
    events = log.events()
    assert list(events.columns) == ["time", "kind", "text"]
    assert list(events["time"]) == [_time(0), _time(1)]
    assert list(events["kind"]) == ["rejected", "reconnect"]
    assert log.last_plan() == (_time(1), {"u_fr": [0, 1], "e_wh": [2.5, 3.0]})
    assert log.state_get("mode") == {"storm_watch": True, "since": "2017-09-11T00:00:00-05:00"}
    assert log.state_get("absent", 7) == 7


def test_the_first_step_fixes_the_offset_not_an_event_before_it(tmp_path):
    log = ServiceLog(tmp_path)
    log.event(_time(0).tz_convert("UTC"), "reconnect", "broker up")
    assert str(log.events()["time"].dt.tz) == "UTC"
    log.append(_time(0).tz_convert("Etc/GMT+5"), _record(0))
    log.append(_time(1).tz_convert("UTC"), _record(1))
    assert log.frame().index.tz == TZ
    assert list(log.frame().index) == [_time(0), _time(1)]
    assert log.events()["time"].dt.tz == TZ
    assert log.events()["time"].iloc[0] == _time(0)


def test_a_closed_log_still_reads_and_refuses_writes(tmp_path):
    log = ServiceLog(tmp_path)
    log.append(_time(0), _record(0))
    log.close()
    log.close()
    assert log.last_time() == _time(0)
    assert len(log.frame()) == 1
    with pytest.raises(ServiceLogError, match="closed"):
        log.append(_time(1), _record(1))


def test_the_log_is_a_write_ahead_log_at_its_schema_version(tmp_path):
    ServiceLog(tmp_path).append(_time(0), _record(0))
    with sqlite3.connect(tmp_path / FILENAME) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION


def _refusal(folder: Path) -> str:
    with pytest.raises(ServiceLogError) as info:
        ServiceLog(folder)
    text = str(info.value)
    assert str(folder / FILENAME) in text and "\n" not in text
    return text


def test_a_file_that_is_not_a_database_is_a_one_line_error(tmp_path):
    garbage = b"this is not a database, only some text long enough to have a header" * 3
    (tmp_path / FILENAME).write_bytes(garbage)
    assert "not a SQLite database" in _refusal(tmp_path)
    assert (tmp_path / FILENAME).read_bytes() == garbage


def test_a_foreign_or_newer_database_is_a_one_line_error(tmp_path):
    with sqlite3.connect(tmp_path / FILENAME) as db:
        db.execute("CREATE TABLE songs (title TEXT)")
    assert "not a hems service log" in _refusal(tmp_path)
    newer = tmp_path / "newer"
    ServiceLog(newer).close()
    with sqlite3.connect(newer / FILENAME) as db:
        db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    assert f"schema version {SCHEMA_VERSION + 1}" in _refusal(newer)


def test_an_older_log_is_a_one_line_error_saying_what_to_do(tmp_path):
    """A log of schema version 1 (before the steps' ``grid_import_wh`` and
    ``always_on_served_wh``): refused, untouched, with what to do."""
    with sqlite3.connect(tmp_path / FILENAME) as db:
        db.execute("CREATE TABLE steps (time TEXT PRIMARY KEY, status TEXT NOT NULL)")
        db.execute("PRAGMA user_version = 1")
    before = (tmp_path / FILENAME).read_bytes()
    text = _refusal(tmp_path)
    assert f"schema version 1, older than this version of hems's ({SCHEMA_VERSION})" in text
    assert "move it away (or use another --state) to start a new log" in text
    assert (tmp_path / FILENAME).read_bytes() == before


def test_a_folder_that_cannot_be_made_is_a_one_line_error(tmp_path):
    (tmp_path / "file").write_text("")
    assert "cannot open" in _refusal(tmp_path / "file")


_CHILD = """
import sys
import pandas as pd
from resilient_hems.service.log import ServiceLog
from resilient_hems.sim.record import DTYPES, Col

log = ServiceLog(sys.argv[1])
start, step = pd.Timestamp("2017-09-11T00:00:00-05:00"), pd.Timedelta(seconds=600)
for i in range(100_000):
    log.append(start + i * step, tuple(
        float(i) + 0.5 if DTYPES[c] == "float64" else i if DTYPES[c] == "int64"
        else f"step {i}" for c in Col))
    print(i, flush=True)
"""


def test_a_kill_9_while_appending_loses_no_step_whose_append_returned(tmp_path):
    """The child prints each step after its append returned; killed mid-run, the log holds
    those steps, and at most the one whose append was committing as the kill came."""
    env = {**os.environ, "PYTHONPATH": str(Path(resilient_hems.__file__).parents[1])}
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(tmp_path)], env=env,
                             stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    printed = [int(child.stdout.readline()) for _ in range(30)]
    child.send_signal(signal.SIGKILL)
    printed += [int(line) for line in child.stdout.read().split()]
    assert child.wait(timeout=30) == -signal.SIGKILL
    n = len(printed)
    assert printed == list(range(n))
    log = ServiceLog(tmp_path)
    frame = log.frame()
    assert len(frame) in (n, n + 1)
    pd.testing.assert_frame_equal(
        frame, _sink_frame([_time(i) for i in range(len(frame))],
                           [_record(i) for i in range(len(frame))]))
    with sqlite3.connect(log.path) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    log.append(_time(len(frame)), _record(len(frame)))
    assert log.last_time() == _time(len(frame))


# an operation of a service over its life: run a step k steps after the last one (k > 1:
# the steps between were missed and are logged so), be down k steps then log them missed,
# restart (reopen the log), or try to log a step again (refused, nothing changes)
_OPS = st.lists(st.one_of(
    st.tuples(st.just("run"), st.integers(1, 4)),
    st.tuples(st.just("missed"), st.integers(0, 3)),
    st.tuples(st.just("reopen"), st.just(0)),
    st.tuples(st.just("again"), st.integers(0, 3)),
), max_size=12)


@settings(max_examples=40, deadline=None)
@given(ops=_OPS)
def test_any_life_of_a_service_gives_one_row_per_step_without_a_gap(ops):
    with tempfile.TemporaryDirectory() as folder:
        log = ServiceLog(folder)
        ran: list[int] = []
        missed: list[int] = []
        nxt = 0
        for op, k in ops:
            if op == "run":
                gap = list(range(nxt, nxt + k - 1))
                log.append_missed([_time(i) for i in gap])
                log.append(_time(nxt + k - 1), _record(nxt + k - 1))
                missed += gap
                ran.append(nxt + k - 1)
                nxt += k
            elif op == "missed":
                log.append_missed([_time(i) for i in range(nxt, nxt + k)])
                missed += range(nxt, nxt + k)
                nxt += k
            elif op == "reopen":
                log.close()
                log = ServiceLog(folder)
            elif nxt > 0:
                with pytest.raises(ServiceLogError):
                    log.append(_time(max(0, nxt - 1 - k)), _record(0))
        frame = log.frame()
        log.close()
        index = frame.index
        assert index.is_unique and index.is_monotonic_increasing
        assert list(index) == [_time(i) for i in range(nxt)]
        if nxt > 1:
            assert (index[1:] - index[:-1] == STEP).all()
        is_missed = frame[Col.STEP_ERROR.value] == MISSED_ERROR
        assert [i for i in range(nxt) if is_missed.iloc[i]] == missed
        assert [i for i in range(nxt) if not is_missed.iloc[i]] == ran
