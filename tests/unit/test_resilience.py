"""The year study of outage windows (``studies.resilience``): the target language, the size
grid, windows and task keys, the per-size table, the Parquet store, failing tasks, and the
same numbers in this process and on a Dask cluster."""

from __future__ import annotations

import math
import re
import shutil
import socket
import time

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from resilient_hems.cli import app
from resilient_hems.cli.common import UserError
from resilient_hems.cli.resilience import parse_range, parse_sizes
from resilient_hems.config import ScenarioConfig
from resilient_hems.studies import resilience as res
from resilient_hems.studies import resilience_results as results
from resilient_hems.studies.engine import StudyInterrupted, open_client
from resilient_hems.studies.resilience_results import (
    Target,
    TargetError,
    cheapest,
    cheapest_answer,
    month_table,
    parse_target,
    size_table,
)
from resilient_hems.studies.scenario import resolve_scenario, run_scenario
from resilient_hems.studies.store import (
    NULLABLE_METRIC_TYPES,
    WALL_CLOCK_COLUMNS,
    StudyLocked,
    TaskStore,
    arrow_table,
)
from resilient_hems.studies.survival import OUTAGE_COLUMN_TYPES
from resilient_hems.systems import PAPER_SIZES, System

A, F = PAPER_SIZES["A"], PAPER_SIZES["F"]


# -- the target language ---------------------------------------------------------------------

@pytest.mark.parametrize(("text", "target"), [
    ("fridge_ok>=0.95", Target("fridge_ok", ">=", 0.95)),
    ("  fridge_ok_tol >  0 ", Target("fridge_ok_tol", ">", 0.0)),
    ("food_ok_usda<=.5", Target("food_ok_usda", "<=", 0.5)),
    ("food_ok_cdc < 1", Target("food_ok_cdc", "<", 1.0)),
    ("fridge_ok>=9.5e-1", Target("fridge_ok", ">=", 0.95)),
])
def test_a_target_is_read(text, target):
    assert parse_target(text) == target


@pytest.mark.parametrize(("text", "message"), [
    ("", "the target is empty; write METRIC OP NUMBER, e.g. fridge_ok>=0.95"),
    ("   ", "the target is empty"),
    (">=0.95", "does not start with a metric name"),
    ("0.95<=fridge_ok", "does not start with a metric name"),
    ("fridge_okk>=0.9", "unknown metric 'fridge_okk' (did you mean fridge_ok?); choose one of "
                        "fridge_ok, fridge_ok_tol, food_ok_usda, food_ok_cdc"),
    ("served>=0.9", "unknown metric 'served'; choose one of fridge_ok,"),
    ("fridge_ok 0.95", "expected a comparison (>=, >, <=, <) after fridge_ok"),
    ("fridge_ok", "expected a comparison"),
    ("fridge_ok=0.95", "'=' is not a comparison here; use >=, >, <= or <"),
    ("fridge_ok==0.95", "'==' is not a comparison here"),
    ("fridge_ok=>0.95", "'=>' is not a comparison here"),
    ("fridge_ok>=", "expected a number after >="),
    ("fridge_ok>=abc", "'abc' is not a number"),
    ("fridge_ok>=0.9x", "'0.9x' is not a number"),
    ("fridge_ok>=nan", "'nan' is not a number"),
    ("fridge_ok>=inf", "'inf' is not a number"),
    ("fridge_ok>=95%", "'95%' is not a number (a share: write 0.95 for 95 %)"),
    ("fridge_ok>=95", "fridge_ok is a share in [0, 1], got 95 (a share: write 0.95 for 95 %)"),
    ("fridge_ok>=-0.1", "fridge_ok is a share in [0, 1], got -0.1"),
    ("fridge_ok>=0.9 and food_ok_cdc>=0.9", "is not a number (one condition only)"),
])
def test_a_bad_target_says_what_was_expected(text, message):
    with pytest.raises(TargetError, match=re.escape(message)):
        parse_target(text)


def test_a_target_compares():
    assert Target("fridge_ok", ">=", 0.95).holds(0.95)
    assert not Target("fridge_ok", ">", 0.95).holds(0.95)
    assert Target("food_ok_cdc", "<", 0.5).holds(0.4)
    assert str(parse_target("fridge_ok >= 0.950")) == "fridge_ok>=0.95"


# -- the cheapest size -----------------------------------------------------------------------

def _entry(size, cost, controller, fridge_ok, errors=0):
    return {"size": size, "cost_usd": cost, "controller": controller, "errors": errors,
            "fridge_ok": fridge_ok, "fridge_ok_tol": fridge_ok, "food_ok_usda": fridge_ok,
            "food_ok_cdc": fridge_ok}


TABLE = [
    _entry("A", 1100, "mpc", 0.90), _entry("B", 1200, "mpc", 0.96),
    _entry("C", 1500, "mpc", 0.99, errors=1), _entry("D", 1600, "mpc", 1.0),
    _entry("E", 1700, "mpc", 1.0), _entry("F", 2200, "mpc", 1.0),
    _entry("A", 1100, "baseline", 0.50), _entry("B", 1200, "baseline", 0.60),
    _entry("C", 1500, "baseline", 0.80), _entry("D", 1600, "baseline", 0.97),
    _entry("E", 1700, "baseline", 0.98), _entry("F", 2200, "baseline", 0.99),
]


def test_the_cheapest_size_meeting_the_target_and_its_runners_up():
    got = cheapest(TABLE, parse_target("fridge_ok>=0.95"), "mpc")
    assert (got["size"], got["cost_usd"], got["fridge_ok"]) == ("B", 1200, 0.96)
    # C meets it too but one of its windows failed: it is not chosen
    assert [r["size"] for r in got["runners_up"]] == ["D", "E", "F"]
    assert got["sizes_with_errors"] == ["C"]


def test_the_cost_saved_by_the_controller_is_one_number():
    answer = cheapest_answer(TABLE, parse_target("fridge_ok>=0.95"), "mpc", ("baseline", "mpc"))
    assert answer["answers"]["baseline"]["size"] == "D"
    assert answer["reference"] == "baseline"
    assert answer["cost_saved_usd"] == 1600 - 1200


def test_no_size_on_the_grid_meets_the_target():
    answer = cheapest_answer(TABLE, parse_target("fridge_ok>=0.995"), "mpc",
                             ("baseline", "mpc"))
    assert answer["answers"]["mpc"]["size"] == "D"
    base = answer["answers"]["baseline"]
    assert base["size"] is None and base["best_on_grid"]["size"] == "F"
    assert answer["cost_saved_usd"] is None
    assert answer["cost_saved_more_than_usd"] == 2200 - 1600


# -- the size grid of the command line --------------------------------------------------------

def test_ranges_and_sizes_of_the_command_line():
    assert parse_range("2:6", "--panels") == [2, 3, 4, 5, 6]
    assert parse_range("4", "--panels") == [4]
    assert parse_range("2, 4:5,4", "--panels") == [2, 4, 5]
    grid = parse_sizes("", "2:3", "1:2")
    assert [(s.name, s.panels, s.strings) for s in grid] == [
        ("p2s1", 2, 1), ("p2s2", 2, 2), ("p3s1", 3, 1), ("p3s2", 3, 2)]
    assert parse_sizes("A,C,F", "", "") == (A, PAPER_SIZES["C"], F)
    assert parse_sizes("", "", "") == tuple(PAPER_SIZES.values())


@pytest.mark.parametrize(("args", "message"), [
    (("", "6:2", "1"), "6:2 is empty"),
    (("", "a", "1"), "'a' is not N or FIRST:LAST"),
    (("", "2:6", ""), "--panels and --strings go together"),
    (("A", "2:6", "1"), "either --sizes or --panels"),
    (("A,Z", "", ""), "unknown size(s) Z"),
    (("A,A", "", ""), "named twice"),
])
def test_bad_sizes_are_refused(args, message):
    with pytest.raises(UserError, match=re.escape(message)):
        parse_sizes(*args)


def test_the_command_refuses_a_bad_target_in_one_line(tmp_path):
    result = CliRunner().invoke(app, ["resilience", "--out", str(tmp_path / "r"),
                                      "--cheapest", "fridge_ok>=95"])
    assert result.exit_code == 2
    assert "--cheapest: target 'fridge_ok>=95': fridge_ok is a share in [0, 1]" in result.output
    assert not (tmp_path / "r").exists()


def test_the_command_refuses_a_size_that_is_not_a_valid_scenario(tmp_path):
    result = CliRunner().invoke(app, ["resilience", "--out", str(tmp_path / "r"),
                                      "--panels", "300", "--strings", "1"])
    assert result.exit_code == 2
    assert "size p300s1 (300 panels, 1 battery strings)" in result.output
    assert "n_panels" in result.output


# -- windows and keys ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def year():
    """The bundled year on the 10-min step, read once for the module."""
    return res.load_weather(res.study_base(res.ScenarioConfig()))


def test_windows_start_at_local_midnight_every_k_days(year):
    weekly = res.window_starts(year, 7)
    assert len(weekly) == 53  # 1 Jan + 52 weeks = 31 Dec
    assert weekly[0].isoformat() == "2017-01-01T00:00:00-05:00"
    assert weekly[-1].isoformat() == "2017-12-31T00:00:00-05:00"
    assert len(res.window_starts(year, 1)) == 365


def test_a_task_is_keyed_by_everything_that_decides_its_result(year):
    spec = res.ResilienceSpec(sizes=(A, F), controllers=("baseline", "mpc"), days=1,
                              every_days=180)
    base = res.study_base(spec.base)
    digest = res.weather_sha256(year)
    tasks = res.make_tasks(spec, base, year, digest)
    assert len(tasks) == 2 * 3 * 2
    assert len({t.key for t in tasks}) == len(tasks)
    assert [t.key for t in res.make_tasks(spec, base, year, digest)] == [t.key for t in tasks]
    other = res.make_tasks(spec, base, year, "another weather")
    assert not {t.key for t in other} & {t.key for t in tasks}
    t = tasks[0]
    assert t.key == res.task_key(res.to_toml(t.config), "baseline", digest)
    assert (t.start, t.end, t.config.simulation.days) == (
        "2017-01-01T00:00:00-05:00", "2017-01-02T00:00:00-05:00", 1.0)
    assert t.config.pv.n_panels == 3 and t.config.battery.capacity_wh == 5400


# -- the per-size table ----------------------------------------------------------------------

def _row(start, not_served, violation=1.0, usda=True, cdc=True, status="ok", size="A"):
    return {"key": f"{size}{start}", "size": size, "panels": 3, "strings": 1,
            "cost_usd": 1100.0, "controller": "baseline", "start": start,
            "end": start.replace("-01T", "-08T"), "month": int(start[5:7]), "status": status,
            "weather_padded": start.startswith("2017-12"),
            "fridge_not_served_h_per_day": not_served,
            "fridge_violation_h_per_day": violation, "secondary_not_served_pct": 10 * violation,
            "food_safe_usda": usda, "food_safe_cdc": cdc}


def test_the_table_counts_shares_tolerance_and_the_worst_window():
    rows = pd.DataFrame([
        _row("2017-01-01T00:00:00-05:00", 0.0),
        _row("2017-02-01T00:00:00-05:00", 0.25 * 6 / 6),  # within tolerance exactly
        _row("2017-03-01T00:00:00-05:00", 2.0, violation=5.0, usda=False),
        _row("2017-04-01T00:00:00-05:00", 2.0, violation=5.0, usda=False, cdc=False),
        _row("2017-12-01T00:00:00-05:00", 0.0),
        {**_row("2017-05-01T00:00:00-05:00", math.nan), "status": "error"},
    ])
    (entry,) = size_table(rows, ["A"], ["baseline"], tolerance_h=0.25)
    assert (entry["windows"], entry["ok"], entry["errors"], entry["padded_windows"]) == (
        6, 5, 1, 1)
    assert entry["fridge_ok"] == pytest.approx(2 / 5)
    assert entry["fridge_ok_tol"] == pytest.approx(3 / 5)
    assert entry["food_ok_usda"] == pytest.approx(3 / 5)
    assert entry["food_ok_cdc"] == pytest.approx(4 / 5)
    assert entry["fridge_not_served_h_per_day_max"] == 2.0
    assert entry["fridge_not_served_h_per_day_median"] == 0.25
    # two windows tie on hours not served and violation: the earlier is the worst
    assert entry["worst"]["start"] == "2017-03-01T00:00:00-05:00"
    assert entry["worst"]["end"] == "2017-03-08T00:00:00-05:00"
    assert entry["worst"]["food_safe_usda"] is False
    months = month_table(rows, ["A"], ["baseline"])["baseline"]["A"]
    assert (months["1"], months["3"], months["5"], months["6"]) == (1.0, 0.0, None, None)


def test_a_window_safe_so_far_or_without_a_verdict_is_not_counted_safe():
    """Food verdicts err towards unsafe: before, ``astype(bool)`` read a missing verdict
    (NaN) as safe and a spell still adding up at the window's end ("safe so far") too."""
    rows = pd.DataFrame([
        {**_row("2017-01-01T00:00:00-05:00", 0.0), "food_usda_open_at_end": False,
         "food_cdc_open_at_end": False},
        {**_row("2017-02-01T00:00:00-05:00", 1.0), "food_usda_open_at_end": True,
         "food_cdc_open_at_end": False},  # the USDA spell open at the end: safe so far
        {**_row("2017-03-01T00:00:00-05:00", 0.5, usda=None, cdc=math.nan),
         "food_usda_open_at_end": False, "food_cdc_open_at_end": False},
    ])
    (entry,) = size_table(rows, ["A"], ["baseline"], tolerance_h=0.25)
    assert entry["food_ok_usda"] == pytest.approx(1 / 3)
    assert entry["food_ok_cdc"] == pytest.approx(2 / 3)
    # the worst window (most hours not served) is safe so far by USDA: not safe
    assert entry["worst"]["start"] == "2017-02-01T00:00:00-05:00"
    assert (entry["worst"]["food_safe_usda"], entry["worst"]["food_safe_cdc"]) == (False, True)


# -- the store -------------------------------------------------------------------------------

def test_parts_of_different_columns_read_back_as_one_table(tmp_path):
    folder = tmp_path / "windows.parquet"
    with TaskStore(folder, batch=2, flush_s=3600,
                   column_types=results.WINDOW_COLUMN_TYPES) as store:
        store.add({"key": "a", "status": "error", "error": "boom", "error_type": "X"})
        store.add({"key": "b", "status": "ok", "fridge_ok": True, "since": None})
        store.add({"key": "c", "status": "ok", "fridge_ok": False, "since": "2017-01-01"})
        # the third row is written when the store closes
        assert len(list(folder.glob("part-*.parquet"))) == 1
    with TaskStore(folder, column_types=results.WINDOW_COLUMN_TYPES) as store:
        store.add({"key": "a", "status": "ok", "fridge_ok": True, "since": None})
    parts = sorted(folder.glob("part-*.parquet"))
    assert [p.name[:11] for p in parts] == ["part-000000", "part-000001", "part-000002"]
    rows = results.read_windows(folder).set_index("key")
    assert sorted(rows.index) == ["a", "b", "c"]
    assert rows.loc["a", "status"] == "ok"  # the later row of a key supersedes the earlier
    assert rows.loc["c", "since"] == "2017-01-01" and pd.isna(rows.loc["b", "since"])


def test_a_folder_has_one_writer_and_loses_no_half_written_part(tmp_path):
    folder = tmp_path / "windows.parquet"
    folder.mkdir()
    (folder / ".part-000007-deadbeef.parquet.tmp").write_bytes(b"half a file")
    with TaskStore(folder, column_types=results.WINDOW_COLUMN_TYPES) as store:
        assert not list(folder.glob(".*.tmp"))
        with pytest.raises(StudyLocked, match="another study is writing"), \
                TaskStore(folder, column_types=results.WINDOW_COLUMN_TYPES):
            pass
        store.add({"key": "a", "status": "ok"})
    assert pq.read_table(next(folder.glob("part-*.parquet"))).num_rows == 1
    assert results.read_windows(tmp_path / "nothing").empty


# -- running tasks ---------------------------------------------------------------------------

def _rows(result: res.ResilienceResult) -> pd.DataFrame:
    rows = result.rows.drop(columns=[c for c in WALL_CLOCK_COLUMNS if c in result.rows])
    return rows.sort_values("key").reset_index(drop=True)


def test_a_failing_task_is_recorded_and_the_rest_finishes(tmp_path, year, monkeypatch):
    real = res.run_scenario

    def flaky(run, weather=None, **kw):
        if run.config.simulation.start.month == 7:  # the window of 2 July
            raise RuntimeError("solver exploded")
        return real(run, weather, **kw)

    monkeypatch.setattr(res, "run_scenario", flaky)
    huge = System("huge", 500, 1)  # 500 panels: beyond pv.n_panels' range
    # 1 January, 2 July and 31 December (which runs into the padding past the data's end)
    spec = res.ResilienceSpec(sizes=(A, huge), controllers=("baseline",), days=1,
                              every_days=182)
    result = res.run_resilience(spec, tmp_path, res.Engine(workers=0), weather=year)
    rows = result.rows.set_index(["size", "start"])
    assert (result.computed, len(rows)) == (6, 6)
    july = rows.loc[("A", "2017-07-02T00:00:00-05:00")]
    assert (july["status"], july["error"]) == ("error", "RuntimeError: solver exploded")
    assert july["error_where"].endswith("in flaky")
    assert (rows.loc["A"]["status"] == "ok").sum() == 2
    bad = rows.loc["huge"]
    assert set(bad["status"]) == {"error"} and set(bad["error_type"]) == {"ConfigError"}
    assert bad["error"].str.contains("n_panels").all()
    padded = result.rows[result.rows["status"] == "ok"].set_index("start")["weather_padded"]
    assert padded.to_dict() == {"2017-01-01T00:00:00-05:00": False,
                                "2017-12-31T00:00:00-05:00": True}
    table = {e["size"]: e for e in result.summary["sizes"]}
    assert (table["A"]["ok"], table["A"]["errors"], table["huge"]["ok"]) == (2, 1, 0)
    assert table["huge"]["fridge_ok"] is None
    # rerun: the errors are results too and nothing runs again, unless asked to
    again = res.run_resilience(spec, tmp_path, res.Engine(workers=0), weather=year)
    assert again.computed == 0
    pd.testing.assert_frame_equal(_rows(again), _rows(result))
    monkeypatch.setattr(res, "run_scenario", real)
    retried = res.run_resilience(spec, tmp_path, res.Engine(workers=0, retry_errors=True),
                                 weather=year)
    assert retried.computed == 4
    assert (retried.rows.set_index(["size", "start"]).loc["A"]["status"] == "ok").all()


def test_a_study_whose_every_task_fails_still_has_a_summary(tmp_path, year):
    spec = res.ResilienceSpec(sizes=(System("huge", 500, 1),), controllers=("baseline",),
                              days=1, every_days=365)
    result = res.run_resilience(spec, tmp_path, res.Engine(workers=0), weather=year)
    (entry,) = result.summary["sizes"]
    assert (entry["ok"], entry["errors"], entry["fridge_ok"], entry["worst"]) == (0, 1, None,
                                                                                 None)
    assert set(result.summary["by_month"]["baseline"]["huge"].values()) == {None}
    answer = cheapest_answer(result.summary["sizes"], parse_target("fridge_ok>=0"),
                             "baseline", ("baseline",))
    assert answer["answers"]["baseline"]["sizes_with_errors"] == ["huge"]
    assert (tmp_path / "served_by_month.png").exists()


@pytest.fixture(scope="module")
def cluster():
    """The study's own local cluster (two single-threaded worker processes), shared by the
    tests of this module through its scheduler address."""
    with open_client(res.Engine(workers=2)) as client:
        yield client.scheduler.address


def test_the_same_numbers_in_this_process_and_on_the_cluster(tmp_path, year, cluster):
    spec = res.ResilienceSpec(sizes=(A, F), controllers=("baseline",), days=1, every_days=180,
                              tolerance_h=0.25)
    # starts 1 January, 30 June, 27 December; the weather is cut after 1 December, so two
    # windows run per size and the third fails
    spec_weather = year.loc[:"2017-12-01"]
    serial = res.run_resilience(spec, tmp_path / "serial", res.Engine(workers=0),
                                weather=spec_weather)
    dask = res.run_resilience(spec, tmp_path / "dask", res.Engine(scheduler=cluster, batch=3),
                              weather=spec_weather)
    assert len(serial.rows) == 2 * 3
    assert len(serial.rows[serial.rows["status"] == "ok"]) == 4
    assert set(dask.rows["worker"]) != set(serial.rows["worker"])
    pd.testing.assert_frame_equal(_rows(dask), _rows(serial))
    assert dask.summary["sizes"] == serial.summary["sizes"]
    # the window past the data's end fails in a worker (the data end on 1 December), is
    # recorded with the weather's message, and the rest finishes
    failed = dask.rows[dask.rows["status"] == "error"]
    assert len(failed) == 2 and set(failed["error_type"]) == {"WeatherError"}
    assert failed["error"].str.contains("step(s) missing", regex=False).all()

    mpc = res.ResilienceSpec(sizes=(A,), controllers=("mpc",), days=1, every_days=365)
    one = res.run_resilience(mpc, tmp_path / "mpc_serial", res.Engine(workers=0), weather=year)
    on_cluster = res.run_resilience(mpc, tmp_path / "mpc_dask", res.Engine(scheduler=cluster),
                                    weather=year)
    assert len(one.rows) == 1 and one.rows["status"].iloc[0] == "ok"
    assert one.rows["solve_time_s_median"].iloc[0] > 0
    pd.testing.assert_frame_equal(_rows(on_cluster), _rows(one))


def test_an_arrow_table_keeps_the_types_of_its_columns():
    table = arrow_table([{"key": "a", "status": "ok", "error": None, "x": 1.5},
                         {"key": "b", "status": "ok", "error": None, "x": 2.0}],
                        results.WINDOW_COLUMN_TYPES)
    assert table.schema.field("error").type == pa.string()
    assert table.schema.field("x").type == pa.float64()


def test_a_part_whose_food_stayed_safe_reads_with_plain_pandas(tmp_path):
    # one part per row: the first part's food-safety times are all None (nothing failed)
    folder = tmp_path / "outages.parquet"
    with TaskStore(folder, batch=1, flush_s=3600, column_types=OUTAGE_COLUMN_TYPES) as store:
        store.add({"key": "a", "status": "ok", "food_unsafe_since_usda": None,
                   "food_unsafe_since_cdc": None})
        store.add({"key": "b", "status": "ok",
                   "food_unsafe_since_usda": "2017-09-11T03:00:00-04:00",
                   "food_unsafe_since_cdc": None})
    assert len(list(folder.glob("part-*.parquet"))) == 2
    rows = pd.read_parquet(folder).set_index("key")  # pyarrow's reader, not read_rows
    assert rows.loc["b", "food_unsafe_since_usda"] == "2017-09-11T03:00:00-04:00"
    assert pd.isna(rows.loc["a", "food_unsafe_since_usda"])


def test_every_metric_a_run_can_leave_none_has_a_type_in_the_store():
    # a safe MPC day and an unsafe baseline day: the metrics left None by either
    day = ScenarioConfig().updated(simulation={"days": 1.0})
    nones = set()
    for controller in ("mpc", "baseline"):
        metrics = run_scenario(resolve_scenario(day, controller)).metrics
        nones |= {k for k, v in metrics.items() if v is None}
    assert "food_unsafe_since_usda" in nones  # the MPC's day kept the food safe
    assert nones <= set(NULLABLE_METRIC_TYPES)


# -- a scheduler that cannot be used, a damaged store, an interrupt (issue 18) ----------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address", [f"tcp://127.0.0.1:{_free_port()}", "tcp://:::x",
                                     "not a url"], ids=["nothing-there", "bad-port", "not-a-url"])
def test_a_scheduler_that_cannot_be_used_is_one_line_within_seconds(tmp_path, address):
    t0 = time.monotonic()
    result = CliRunner().invoke(app, ["resilience", "--out", str(tmp_path / "r"),
                                      "--sizes", "A", "--every-days", "60",
                                      "--scheduler", address])
    elapsed = time.monotonic() - t0
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --scheduler ")
    assert address in lines[0] or repr(address) in lines[0]
    assert "Traceback" not in result.output
    assert elapsed < 10.0
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_a_local_cluster_that_does_not_start_is_one_line_not_a_hang(tmp_path, monkeypatch):
    """A CI run once waited its whole 90 min at the test above's cluster; whatever holds a
    cluster's start, the study now says so within engine.CLUSTER_START_S."""
    import threading

    from resilient_hems.studies import engine

    never = threading.Event()
    monkeypatch.setattr(engine, "_new_cluster", lambda _engine: never.wait())
    monkeypatch.setattr(engine, "CLUSTER_START_S", 0.5)
    t0 = time.monotonic()
    result = CliRunner().invoke(app, ["resilience", "--out", str(tmp_path / "r"), "--sizes", "A",
                                      "--every-days", "180", "--workers", "2"])
    never.set()  # the starter thread left behind ends
    assert time.monotonic() - t0 < 30
    assert result.exit_code == 2, result.output
    assert "did not start within 0.5 s" in result.output
    assert "Traceback" not in result.output


STUDY = ["resilience", "--sizes", "A", "--controllers", "baseline", "--days", "1",
         "--every-days", "180", "--workers", "0", "--batch", "1"]
"""Three 1-day baseline windows in this process, one part each."""


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """The study run through once."""
    out = tmp_path_factory.mktemp("straight")
    result = CliRunner().invoke(app, [*STUDY, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def _stored(folder) -> pd.DataFrame:
    rows = results.read_windows(folder / "windows.parquet")
    rows = rows.drop(columns=[c for c in WALL_CLOCK_COLUMNS if c in rows])
    return rows.sort_values("key").reset_index(drop=True)


@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage"])
def test_a_damaged_part_is_set_aside_and_its_task_computed_again(tmp_path, straight, damage):
    out = tmp_path / "r"
    shutil.copytree(straight, out)
    parts = sorted((out / "windows.parquet").glob("part-*.parquet"))
    assert len(parts) == 3
    part = parts[1]
    data = part.read_bytes()
    part.write_bytes({"truncated": data[:len(data) // 2], "empty": b"",
                      "garbage": bytes(range(256)) * 8}[damage])
    result = CliRunner().invoke(app, [*STUDY, "--out", str(out)])
    assert result.exit_code == 0, result.output
    notes = [line for line in result.output.splitlines() if line.startswith("note:")]
    assert len(notes) == 1
    assert part.name in notes[0] and "does not read back" in notes[0]
    assert f"set aside as {part.name}.damaged, its tasks are computed again" in notes[0]
    assert "1 task(s) run, 2 found done" in result.output
    assert (out / "windows.parquet" / f"{part.name}.damaged").exists()
    pd.testing.assert_frame_equal(_stored(out), _stored(straight))
    # set aside once: the next run finds everything done and says nothing
    again = CliRunner().invoke(app, [*STUDY, "--out", str(out)])
    assert "note:" not in again.output and "0 task(s) run, 3 found done" in again.output


def test_a_store_path_that_is_a_file_is_one_line(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    result = CliRunner().invoke(app, [*STUDY, "--out", str(afile)])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        f"error: --out {afile}: is a file, not a folder; choose another path"]
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "windows.parquet").write_text("not a folder")
    result = CliRunner().invoke(app, [*STUDY, "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        f"error: {tmp_path / 'r' / 'windows.parquet'}: is a file, not the study's results "
        "folder; move it away or choose another --out"]


def test_an_interrupted_study_keeps_what_it_ran_and_says_so(tmp_path, year, monkeypatch):
    real, calls = res.run_scenario, []

    def interrupted_at_the_third(run, weather=None, **kw):
        calls.append(run.config.simulation.start)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(run, weather, **kw)

    monkeypatch.setattr(res, "run_scenario", interrupted_at_the_third)
    spec = res.ResilienceSpec(sizes=(A,), controllers=("baseline",), days=1, every_days=90)
    engine = res.Engine(workers=0, batch=50, flush_s=3600)
    with pytest.raises(StudyInterrupted) as info:
        res.run_resilience(spec, tmp_path, engine, weather=year)
    # the two rows held in memory were written, the interrupted task was not recorded
    assert (info.value.stored, info.value.total) == (2, 5)
    assert len(results.read_windows(tmp_path / "windows.parquet")) == 2
    monkeypatch.setattr(res, "run_scenario", real)
    again = res.run_resilience(spec, tmp_path, engine, weather=year)
    assert (again.computed, again.skipped) == (3, 2)
