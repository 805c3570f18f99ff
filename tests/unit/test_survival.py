"""The survival study (``studies.survival``, ``hems survival``): one run's survival times, the
curves and resilience hours from the rows, conservative verdicts on failed and unknown runs,
the target grammar, a tiny end-to-end run through the command, and agreement with the year
study (``hems resilience``) on the same windows."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import warnings

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from resilient_hems.cli.survival import app
from resilient_hems.config import to_toml
from resilient_hems.exogenous import build_exogenous
from resilient_hems.food_safety import food_safety_metrics
from resilient_hems.sim.record import Col
from resilient_hems.studies import resilience as res
from resilient_hems.studies import scenario as scn
from resilient_hems.studies import survival as sv
from resilient_hems.studies.resilience_results import TargetError, size_table
from resilient_hems.studies.store import WALL_CLOCK_COLUMNS
from resilient_hems.systems import PAPER_SIZES, System

A = PAPER_SIZES["A"]
CURVE_COLUMNS = ["size", "panels", "strings", "cost_usd", "controller", "duration_h",
                 "p_fridge_served", "p_food_safe_usda", "p_food_safe_cdc", "n_starts"]


def _rows(times: list[tuple[float, float, float]], status: list[str] | None = None,
          size: str = "A", controller: str = "mpc", run_h: float = 48.0) -> pd.DataFrame:
    """Hand-made rows: (fridge, USDA, CDC) times [h] per start."""
    status = status or ["ok"] * len(times)
    return pd.DataFrame([{
        "key": f"{size}{controller}{i}", "size": size, "controller": controller,
        "status": s, "month": 1 + i % 12, "start_hour": (6 * i) % 24, "run_h": run_h,
        "fridge_served_h": f, "food_safe_usda_h": u, "food_safe_cdc_h": c,
    } for i, ((f, u, c), s) in enumerate(zip(times, status, strict=True))])


def _curve(curves, metric, duration_h, controller="mpc", size="A"):
    (c,) = [c for c in curves if c["duration_h"] == duration_h
            and c["controller"] == controller and c["size"] == size]
    return c[metric]


# -- the curves from the rows ------------------------------------------------------------------

def test_the_curve_and_resilience_hours_of_hand_made_times():
    # three starts: the fridge unserved from 10 h and from 30 h, and served to the end (48 h)
    rows = _rows([(10.0, 12.0, 48.0), (30.0, 5.0, 48.0), (48.0, 48.0, 3.5)])
    curves = sv.curve_rows(rows, [A], ["mpc"], np.arange(1, 49))
    assert len(curves) == 48 and list(curves[0]) == CURVE_COLUMNS
    expected = {1: 1.0, 10: 1.0, 11: 2 / 3, 20: 2 / 3, 30: 2 / 3, 31: 1 / 3, 40: 1 / 3,
                48: 1 / 3}
    for d, p in expected.items():
        assert _curve(curves, "p_fridge_served", d) == pytest.approx(p), d
    assert [_curve(curves, "p_food_safe_usda", d) for d in (5, 6, 12, 13, 48)] == \
        pytest.approx([1.0, 2 / 3, 2 / 3, 1 / 3, 1 / 3])
    # 3.5 h proven safe: survives 1, 2 and 3 h, not 4 h
    assert [_curve(curves, "p_food_safe_cdc", d) for d in (3, 4)] == pytest.approx([1, 2 / 3])
    assert {c["n_starts"] for c in curves} == {3}
    (entry,) = sv.resilience_table(rows, [A], ["mpc"])
    assert (entry["resilience_h_min"], entry["resilience_h_max"]) == (10.0, 48.0)
    assert entry["resilience_h_mean"] == pytest.approx((10 + 30 + 48) / 3)
    assert (entry["n_starts"], entry["errors"], entry["unknown"],
            entry["served_throughout"]) == (3, 0, 0, 1)
    cells = sv.month_hour_table(rows, [A], ["mpc"])
    assert [(c["month"], c["start_hour"], c["resilience_h_mean"]) for c in cells] == [
        (1, 0, 10.0), (2, 6, 30.0), (3, 12, 48.0)]


def test_where_a_larger_system_survived_less_is_found_start_by_start():
    starts = ["2017-01-01", "2017-01-02", "2017-01-03"]
    a = _rows([(10.0, 20.0, 48.0), (30.0, 30.0, 48.0), (48.0, 48.0, 48.0)], size="A")
    # B: more PV; the fridge unserved 5 h sooner on the second start, CDC 2 h sooner on
    # the first; its third run failed, so that start is not compared
    b = _rows([(10.0, 20.0, 46.0), (25.0, 31.0, 48.0), (1.0, 1.0, 1.0)],
              status=["ok", "ok", "error"], size="B")
    c = _rows([(12.0, 20.0, 48.0), (30.0, 30.0, 48.0), (48.0, 48.0, 48.0)], size="C")
    rows = pd.concat([g.assign(start=starts) for g in (a, b, c)], ignore_index=True)
    sizes = [PAPER_SIZES[n] for n in "ABC"]
    found = {(e["smaller"], e["larger"], e["time"]): e for e in sv.size_order(rows, sizes, ["mpc"])}
    # B (4 panels, 1 string) and C (3 panels, 2 strings): neither has all of the other
    assert {(s, lg) for s, lg, _ in found} == {("A", "B"), ("A", "C")}
    fridge = found["A", "B", "fridge_served_h"]
    assert (fridge["starts"], fridge["starts_worse"], fridge["worst_start"],
            fridge["worst_shortfall_h"]) == (2, 1, "2017-01-02", 5.0)
    assert found["A", "B", "food_safe_cdc_h"]["worst_shortfall_h"] == 2.0
    assert found["A", "B", "food_safe_usda_h"]["starts_worse"] == 0
    assert found["A", "B", "food_safe_usda_h"]["worst_start"] is None
    assert all(found["A", "C", t]["starts_worse"] == 0 for t in sv.CURVES.values())
    assert found["A", "C", "fridge_served_h"]["starts"] == 3


def test_a_failed_or_unknown_run_survives_nothing():
    rows = _rows([(48.0, 48.0, 48.0), (math.nan, math.nan, math.nan), (48.0, math.nan, 48.0),
                  (48.0, 48.0, 48.0)], status=["ok", "error", "ok", "ok"])
    curves = sv.curve_rows(rows, [A], ["mpc"], [1, 24, 48])
    # the failed task and the unknown USDA time count as not surviving even 1 h
    assert [_curve(curves, "p_fridge_served", d) for d in (1, 48)] == [0.75, 0.75]
    assert [_curve(curves, "p_food_safe_usda", d) for d in (1, 48)] == [0.5, 0.5]
    # a failed task's stored times are not believed
    rows.loc[1, ["fridge_served_h", "food_safe_usda_h", "food_safe_cdc_h"]] = 48.0
    assert _curve(sv.curve_rows(rows, [A], ["mpc"], [1]), "p_food_safe_cdc", 1) == 0.75
    (entry,) = sv.resilience_table(rows, [A], ["mpc"])
    assert (entry["errors"], entry["unknown"], entry["resilience_h_min"]) == (1, 0, 0.0)
    assert entry["resilience_h_mean"] == pytest.approx(36.0)
    # rows of failed tasks only have no time columns at all
    only_failed = pd.DataFrame([{"key": "k", "size": "A", "controller": "mpc",
                                 "status": "error", "month": 1, "start_hour": 0}])
    curves = sv.curve_rows(only_failed, [A], ["mpc"], [1])
    assert curves[0]["p_fridge_served"] == 0.0 and curves[0]["n_starts"] == 1
    assert sv.resilience_table(only_failed, [A], ["mpc"])[0]["resilience_h_max"] == 0.0
    # no start at all: no share, never a made-up one
    none = sv.curve_rows(_rows([]), [A], ["mpc"], [1])
    assert none[0]["p_fridge_served"] is None and none[0]["n_starts"] == 0


times_h = st.one_of(st.floats(0, 200, allow_nan=False), st.just(math.nan))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(times_h, times_h, times_h, st.sampled_from(["ok", "ok", "error"])),
                min_size=1, max_size=30),
       st.integers(1, 200))
def test_no_share_increases_with_the_duration(starts, max_h):
    rows = _rows([s[:3] for s in starts], status=[s[3] for s in starts])
    curves = sv.curve_rows(rows, [A], ["mpc"], np.arange(1, max_h + 1))
    for metric in sv.CURVES:
        p = np.array([c[metric] for c in curves])
        assert ((p >= 0) & (p <= 1)).all()
        assert (np.diff(p) <= 0).all(), metric


# -- one run's survival times ------------------------------------------------------------------

def _run(n: int, not_served: set[int], unpowered: set[int], warm: set[int], step_s=600.0):
    """A run of ``n`` steps as step records (the columns survival_times reads) and its
    food-safety metrics (the real rules): the fridge asks for power every step and gets none
    in ``not_served``; no energy for it in ``unpowered``; warm samples (end of step k) in
    ``warm``."""
    times = pd.date_range("2017-01-01", periods=n, freq=f"{step_s:g}s", tz="-05:00")
    powered = np.array([k not in not_served for k in range(n)])
    ts = pd.DataFrame({Col.CMD_U_FR.value: np.ones(n, int), Col.T_FR_C.value: np.full(n, 3.0),
                       Col.PLANT_FRIDGE_ON.value: powered.astype(int)}, index=times)
    t_next = np.array([6.0 if k in warm else 3.0 for k in range(n)])
    metrics = food_safety_metrics(times, np.full(n, 3.0), t_next, np.ones(n, bool), powered,
                                  np.array([k not in unpowered for k in range(n)]), step_s)
    return ts, metrics


def test_the_survival_times_of_one_run():
    # 48 steps of 10 min (8 h): fridge first not served in step 30 (5 h), 13 warm samples
    # from step 6 (USDA fails at the end of step 18: 3 h 10 min), CDC never
    ts, m = _run(48, not_served={30}, unpowered=set(), warm=set(range(6, 19)))
    t = sv.survival_times(ts, m, 600.0, 4.0)
    assert t["run_h"] == 8.0
    assert t["fridge_served_h"] == 5.0
    assert t["fridge_first_not_served"] == "2017-01-01T05:00:00-05:00"
    assert t["food_unsafe_after_usda_h"] == pytest.approx(19 / 6)
    assert t["food_safe_usda_h"] == pytest.approx(3.0)  # an outage of 3 h is safe, 3 h 10 not
    assert t["food_safe_cdc_h"] == 8.0 and math.isnan(t["food_unsafe_after_cdc_h"])


def test_a_compressor_not_known_to_be_powered_counts_as_not_served():
    """A plant that reports no truth records -1 (unknown) in ``plant_fridge_on``: the fridge
    time errs towards "not served" (``metrics.fridge_needs``, the metric's definition too)."""
    ts, m = _run(48, not_served=set(), unpowered=set(), warm=set())
    ts.iloc[12, ts.columns.get_loc(Col.PLANT_FRIDGE_ON.value)] = -1
    assert sv.survival_times(ts, m, 600.0, 4.0)["fridge_served_h"] == 2.0


def test_an_outage_of_exactly_the_cdc_limit_is_not_survived():
    # 4 h without power from the start: CDC ("4 h or more") fails at 4 h, so the longest
    # outage it proves safe is one step shorter, and a 4-h outage is not survived
    ts, m = _run(48, not_served=set(), unpowered=set(range(24)), warm=set())
    t = sv.survival_times(ts, m, 600.0, 4.0)
    assert t["food_unsafe_after_cdc_h"] == 4.0
    assert t["food_safe_cdc_h"] == pytest.approx(4.0 - 1 / 6)
    assert sv.survival_curve([t["food_safe_cdc_h"]], [3, 4]).tolist() == [1.0, 0.0]
    # a fridge warm before the run fails USDA at its start: nothing is proven
    ts, m = _run(6, not_served=set(), unpowered=set(), warm=set())
    m = {**m, "food_safe_usda": False, "food_unsafe_since_usda": "2017-01-01T00:00:00-05:00"}
    assert sv.survival_times(ts, m, 600.0, 4.0)["food_safe_usda_h"] == 0.0
    # a verdict without its time (or no verdict) is unknown, never safe
    for bad in ({"food_safe_usda": False, "food_unsafe_since_usda": None},
                {"food_safe_usda": None}):
        assert math.isnan(sv.survival_times(ts, {**m, **bad}, 600.0, 4.0)["food_safe_usda_h"])


def test_a_spell_still_adding_up_at_the_end_is_not_proven_for_the_whole_run():
    # 48 steps (8 h): warm for the last 6 steps (1 h, under USDA's 2 h) and without power
    # for the last 12 (2 h, under CDC's 4 h): both "safe so far", so every outage shorter
    # than the run survives, but not one of the run's whole length (unknown: as the year
    # study's share), and the curve stays monotone
    ts, m = _run(48, not_served=set(), unpowered=set(range(36, 48)), warm=set(range(42, 48)))
    assert (m["food_safe_usda"], m["food_usda_open_at_end"]) == (True, True)
    assert (m["food_safe_cdc"], m["food_cdc_open_at_end"]) == (True, True)
    t = sv.survival_times(ts, m, 600.0, 4.0)
    for rule in ("usda", "cdc"):
        assert t[f"food_safe_{rule}_h"] == pytest.approx(8.0 - 1 / 6)
        assert math.isnan(t[f"food_unsafe_after_{rule}_h"])
        assert sv.survival_curve([t[f"food_safe_{rule}_h"]], [7, 8]).tolist() == [1.0, 0.0]
    # a verdict that does not say whether its spell was open counts as open
    t = sv.survival_times(ts, {**m, "food_usda_open_at_end": None}, 600.0, 4.0)
    assert t["food_safe_usda_h"] == pytest.approx(8.0 - 1 / 6)


def test_the_starts_are_every_h_hours_and_the_year_studys_windows_at_24k():
    index = pd.date_range("2017-01-01", "2017-12-31 23:50", freq="10min", tz="-05:00")
    weather = pd.DataFrame({"ghi": 0.0}, index=index)
    assert (sv.outage_starts(weather, 24) == res.window_starts(weather, 1)).all()
    assert (sv.outage_starts(weather, 168) == res.window_starts(weather, 7)).all()
    five = sv.outage_starts(weather, 5)
    assert len(five) == 1752 and five[1].isoformat() == "2017-01-01T05:00:00-05:00"
    assert five[-1] <= pd.Timestamp("2017-12-31 23:00", tz="-05:00")
    assert len(sv.outage_starts(weather, 24, max_starts=2)) == 2
    with pytest.raises(ValueError, match="not a whole number of hours"):
        sv.SurvivalSpec(max_days=0.3)


# -- the target grammar --------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "expected"), [
    ("p_food_safe_usda@72h>=0.95", ("p_food_safe_usda", 72, ">=", 0.95)),
    (" p_fridge_served @ 3d > 0.5 ", ("p_fridge_served", 72, ">", 0.5)),
    ("p_food_safe_cdc@1h<=1", ("p_food_safe_cdc", 1, "<=", 1.0)),
    ("p_food_safe_cdc@0.5d<.25", ("p_food_safe_cdc", 12, "<", 0.25)),
    ("p_fridge_served@168h>=9.5e-1", ("p_fridge_served", 168, ">=", 0.95)),
])
def test_a_target_is_read(text, expected):
    t = sv.parse_survival_target(text, max_h=168)
    assert (t.metric, t.duration_h, t.op, t.value) == expected
    assert str(sv.parse_survival_target("p_food_safe_usda@3d >= 0.950")) == \
        "p_food_safe_usda@72h>=0.95"
    assert t.holds(t.value) == (t.op in (">=", "<="))


@pytest.mark.parametrize(("text", "message"), [
    ("", "the target is empty; write METRIC@DURATION OP SHARE"),
    (">=0.95", "does not start with a metric name"),
    ("p_food_safe_usd@72h>=0.9", "unknown metric 'p_food_safe_usd' (did you mean "
                                 "p_food_safe_usda?); choose one of p_fridge_served, "
                                 "p_food_safe_usda, p_food_safe_cdc"),
    ("fridge_ok>=0.9", "unknown metric 'fridge_ok' (a share of hems resilience's"),
    ("p_food_safe_usda>=0.95", "expected @DURATION after p_food_safe_usda"),
    ("p_food_safe_usda@>=0.95", "expected a duration after @"),
    ("p_food_safe_usda@72>=0.95", "the duration 72 needs a unit, h or d"),
    ("p_food_safe_usda@3w>=0.95", "'w' is not a unit of the duration; use h"),
    ("p_food_safe_usda@0h>=0.95", "the duration 0h is shorter than 1 h"),
    ("p_food_safe_usda@1.5h>=0.95", "the duration 1.5h is 1.5 h; the curves are on whole"),
    ("p_food_safe_usda@8d>=0.95", "the duration 8d (192 h) is longer than the study's "
                                  "outages (168 h, --max-days 7)"),
    ("p_food_safe_usda@72h 0.95", "expected a comparison (>=, >, <=, <) after "
                                  "p_food_safe_usda@72h"),
    ("p_food_safe_usda@72h==0.95", "'==' is not a comparison here"),
    ("p_food_safe_usda@72h=>0.95", "'=>' is not a comparison here"),
    ("p_food_safe_usda@72h>=", "expected a number after >="),
    ("p_food_safe_usda@72h>=__import__('os')", "is not a number"),
    ("p_food_safe_usda@72h>=95%", "'95%' is not a number (a share: write 0.95 for 95 %)"),
    ("p_food_safe_usda@72h>=95", "is a share in [0, 1], got 95 (a share: write 0.95"),
    ("p_food_safe_usda@72h>=0.9 and p_fridge_served@1d>=0.9", "(one condition only)"),
])
def test_a_bad_target_says_what_is_wrong(text, message):
    with pytest.raises(TargetError, match=re.escape(message)):
        sv.parse_survival_target(text, max_h=168)


# -- a tiny study, end to end ----------------------------------------------------------------

QUICK = ["--quick", "--start-every-h", "48", "--workers", "0", "--batch", "1",
         "--cheapest", "p_food_safe_usda@1d>=0.95"]
"""1-day outages on system A from 1 and 3 January, 00:00, both controllers, in this
process (the 3 January start leaves the baseline's fridge unserved at 23:40)."""


@pytest.fixture(scope="module")
def year():
    """The bundled year on the 10-min step, read once for the module."""
    return res.load_weather(res.study_base(res.ScenarioConfig()))


@pytest.fixture(scope="module")
def study_year(year):
    """The study reads the year from this module's copy (reading it takes seconds)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sv, "load_weather", lambda _cfg: year)
        yield year


@pytest.fixture(scope="module")
def quick(tmp_path_factory, study_year):
    out = tmp_path_factory.mktemp("survival")
    result = CliRunner().invoke(app, [*QUICK, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, result.output


def test_a_quick_study_writes_its_curves_resilience_hours_and_figures(quick, study_year):
    out, output = quick
    summary = json.loads((out / "survival.json").read_text())
    assert summary["study"]["starts"] == 2 and summary["study"]["max_h"] == 24
    curves = summary["curves"]
    assert all(list(c) == CURVE_COLUMNS for c in curves)
    assert [c["duration_h"] for c in curves] == [*range(1, 25)] * 2
    assert {(c["size"], c["controller"], c["n_starts"]) for c in curves} == {
        ("A", "baseline", 2), ("A", "mpc", 2)}
    for e in summary["resilience"]:
        assert e["resilience_h_min"] <= e["resilience_h_mean"] <= e["resilience_h_max"] <= 24
    assert set(summary["cheapest"]["answers"]) == {"mpc", "baseline"}
    for name in summary["study"]["figures"]:
        assert (out / name).stat().st_size > 10_000, name
    assert "4 task(s) run, 0 found done; 4 ok, 0 failed" in output
    rows = sv.read_outages(out / "outages.parquet")
    assert len(rows) == 4 and set(rows["start_hour"]) == {0}
    # the same command again runs nothing and writes the same numbers
    again = CliRunner().invoke(app, [*QUICK, "--out", str(out)])
    assert again.exit_code == 0 and "0 task(s) run, 4 found done" in again.output
    assert json.loads((out / "survival.json").read_text())["curves"] == curves


def test_the_command_refuses_bad_input_in_one_line(tmp_path):
    for args, message in [
        (["--cheapest", "p_food_safe_usda@3d>=0.95"], "error: --cheapest: target "
         "'p_food_safe_usda@3d>=0.95': the duration 3d (72 h) is longer than the study's "
         "outages (24 h, --max-days 1)"),
        (["--max-days", "0.3"], "error: --max-days 0.3: not a whole number of hours"),
        (["--controllers", "mpc", "--controller", "baseline", "--cheapest",
          "p_fridge_served@1h>0"], "error: --controller 'baseline' is not among"),
        (["--sizes", "A", "--panels", "2"], "error: give either --sizes or --panels"),
        (["--panels", "500", "--strings", "1"], "n_panels"),
    ]:
        result = CliRunner().invoke(app, ["--quick", "--workers", "0",
                                          "--out", str(tmp_path / "s"), *args])
        assert result.exit_code == 2, (args, result.output)
        lines = [line for line in result.output.splitlines() if line.startswith("error:")]
        assert len(lines) == 1 and message in result.output, result.output
        assert "Traceback" not in result.output
        assert not (tmp_path / "s").exists()


def test_the_outages_agree_with_the_year_study_on_its_windows(quick, year):
    """"Served throughout D days" and "food safe for D days" of the survival rows are the
    year study's verdicts on the same windows (1-day windows, for the test's time: the
    same scenarios, hence the same keys, as 7-day ones would be)."""
    out, _ = quick
    rows = sv.read_outages(out / "outages.parquet")
    base = res.study_base(res.ScenarioConfig())
    spec = res.ResilienceSpec(sizes=(A,), controllers=("baseline", "mpc"), days=1,
                              every_days=2)
    tasks = res.make_tasks(spec, base, year, res.weather_sha256(year))[:4]  # 1 and 3 Jan
    windows = pd.DataFrame([res.run_window(t, year) for t in tasks])
    assert sorted(windows["key"]) == sorted(rows["key"])  # the very same scenarios
    mine = rows.set_index("key").loc[windows["key"]]
    assert (mine["status"] == "ok").all() and (windows["status"] == "ok").all()
    full = mine["run_h"].to_numpy()
    assert (full == 24.0).all()
    served = mine["fridge_served_h"].to_numpy() >= full
    assert served.tolist() == (windows["fridge_not_served_h_per_day"] == 0).tolist()
    for rule in ("usda", "cdc"):  # safe for good: safe, and no spell open at the end
        assert (mine[f"food_safe_{rule}_h"].to_numpy() >= full).tolist() == (
            windows[f"food_safe_{rule}"].astype(bool)
            & ~windows[f"food_{rule}_open_at_end"].astype(bool)).tolist()
    assert not served.all()  # the comparison sees a window that is not served
    # the curves at D days are the year study's shares of its windows, the food's counting
    # a window that ends inside a spell ("safe so far") as not safe in both
    curves = json.loads((out / "survival.json").read_text())["curves"]
    for e in size_table(windows, ["A"], ["baseline", "mpc"], tolerance_h=0.25):
        at = {m: _curve(curves, m, 24, e["controller"]) for m in sv.CURVES}
        assert at == pytest.approx({"p_fridge_served": e["fridge_ok"],
                                    "p_food_safe_usda": e["food_ok_usda"],
                                    "p_food_safe_cdc": e["food_ok_cdc"]})
    # and every metric of the run is the same number (None and NaN alike: missing), but
    # the solve times, which are the machine's
    metrics = [c for c in windows.columns
               if c not in sv.OUTAGE_COLUMN_TYPES and c not in WALL_CLOCK_COLUMNS]
    assert metrics and set(metrics) <= set(mine.columns)

    def values(frame: pd.DataFrame) -> pd.DataFrame:
        frame = frame[metrics].reset_index(drop=True).astype(object)
        return frame.where(frame.notna(), None)

    pd.testing.assert_frame_equal(values(mine), values(windows))


def test_a_size_that_is_not_a_valid_scenario_is_recorded_and_survives_nothing(tmp_path):
    spec = sv.SurvivalSpec(sizes=(System("huge", 500, 1),), controllers=("baseline",),
                           max_days=1, max_starts=2)
    index = pd.date_range("2017-01-01", "2017-01-04", freq="10min", tz="-05:00",
                          inclusive="left")
    weather = pd.DataFrame({"ghi": 0.0, "dni": 0.0, "temp_air": 20.0, "wind_speed": 1.0},
                           index=index)
    result = sv.run_survival(spec, tmp_path, sv.Engine(workers=0), weather=weather,
                             figures=False)
    assert set(result.rows["status"]) == {"error"}
    assert set(result.rows["error_type"]) == {"ConfigError"}
    (entry,) = result.summary["resilience"]
    assert (entry["errors"], entry["resilience_h_max"]) == (2, 0.0)
    assert {c["p_food_safe_usda"] for c in result.summary["curves"]} == {0.0}


# -- what the tasks of one process share -----------------------------------------------------------

F = PAPER_SIZES["F"]


def _same_bits(a, b, path="exo"):
    """``a`` and ``b`` alike to the bit: arrays (dtype, shape, bytes), frames (values,
    index and its unit and freq, columns, attrs), dataclasses field by field."""
    if isinstance(a, pd.DataFrame):
        pd.testing.assert_frame_equal(a, b, check_exact=True, check_freq=True)
        assert a.attrs == b.attrs, path
        assert a.to_numpy().tobytes() == b.to_numpy().tobytes(), path
        _same_bits(a.index, b.index, f"{path}.index")
    elif isinstance(a, pd.DatetimeIndex):
        assert a.dtype == b.dtype and a.freq == b.freq and a.equals(b), path
    elif isinstance(a, np.ndarray):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), path
        assert a.tobytes() == b.tobytes(), path
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            _same_bits(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    else:
        assert a == b, path


def _kept_warnings(f, *args):
    """f(*args) and the warnings a task's row keeps (``engine.task_row``: UserWarnings)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = f(*args)
    return out, [(w.category, str(w.message)) for w in caught
                 if issubclass(w.category, UserWarning)]


def test_the_shared_inputs_are_build_exogenous_bit_for_bit(year, monkeypatch):
    """Sizes, controllers, a start off midnight, windows past the year's end (padded, and
    on the row held past the file's end), with caches small enough to evict: every field
    of the series, and every warning, as build_exogenous gives them alone."""
    monkeypatch.setattr(scn, "SHARE_AFTER", 0)
    monkeypatch.setattr(scn, "SHARED_PV", 1)
    monkeypatch.setattr(scn, "SHARED_WARMUPS", 2)
    scn.clear_shared_inputs()
    base = res.study_base(res.ScenarioConfig())
    tz = year.index.tz
    windows = [(A, "mpc", "2017-07-01 00:00", 7.0), (A, "baseline", "2017-07-01 00:00", 7.0),
               (F, "baseline", "2017-07-01 00:00", 7.0), (A, "mpc", "2017-03-14 13:20", 1.0),
               (A, "baseline", "2017-12-31 00:00", 7.0), (A, "mpc", "2017-12-31 23:50", 1.0),
               (A, "mpc", "2017-07-01 00:00", 7.0)]
    padded = 0
    for size, controller, start, days in windows:
        layer = res.window_layer(pd.Timestamp(start, tz=tz), days)
        cfg = scn.resolve_scenario(base, controller, system=size, options=[layer]).config
        fresh, said = _kept_warnings(build_exogenous, cfg, year)
        shared, says = _kept_warnings(scn.shared_exogenous, cfg, year)
        _same_bits(fresh, shared)
        assert says == said, (start, says, said)
        padded += bool(said)
        shared.pv_wh[:] = -1.0  # a task's series are its own: nothing kept changes
        shared.house_state_c[:] = -1.0
        _same_bits(fresh, scn.shared_exogenous(cfg, year))
    assert padded == 2  # the two windows past the end said so, as alone
    held = scn.shared_inputs_held()
    assert (held["stretches"], held["pv"], held["warmups"]) == (2, 2, 4)  # 7 d and 1 d
    scn.clear_shared_inputs()
    assert scn.shared_inputs_held()["stretches"] == 0


def test_a_process_shares_a_frame_once_it_has_run_a_few_windows_of_it(year, monkeypatch):
    """The year's series cost about ten windows' inputs: the first SHARE_AFTER windows of a
    frame are computed alone (a study of a few tasks never pays for the year), the next
    ones sliced from it, all the same series."""
    monkeypatch.setattr(scn, "SHARE_AFTER", 2)
    scn.clear_shared_inputs()
    base = res.study_base(res.ScenarioConfig())
    held = []
    for day in (1, 2, 3, 4):
        layer = res.window_layer(pd.Timestamp(f"2017-07-{day:02d}", tz=year.index.tz), 1.0)
        cfg = scn.resolve_scenario(base, "baseline", system=A, options=[layer]).config
        _same_bits(build_exogenous(cfg, year), scn.shared_exogenous(cfg, year))
        held.append(scn.shared_inputs_held()["stretches"])
    assert held == [0, 0, 1, 1]
    scn.clear_shared_inputs()


def test_weather_that_cannot_be_shared_is_computed_alone(year, monkeypatch):
    """Weather off the simulation step is resampled (with its warning) as build_exogenous
    does; a frame with a gap is not shared: a window clear of the gap gets the same series,
    one over it the same error."""
    monkeypatch.setattr(scn, "SHARE_AFTER", 0)
    scn.clear_shared_inputs()
    base, tz = res.study_base(res.ScenarioConfig()), year.index.tz

    def config(start: str):
        layer = res.window_layer(pd.Timestamp(start, tz=tz), 1.0)
        return scn.resolve_scenario(base, "baseline", system=A, options=[layer]).config

    coarse = year.iloc[::3]  # 30 min
    fresh, said = _kept_warnings(build_exogenous, config("2017-07-01"), coarse)
    shared, says = _kept_warnings(scn.shared_exogenous, config("2017-07-01"), coarse)
    _same_bits(fresh, shared)
    assert says == said and said
    gap = year.drop(year.index[100])  # 1 January, 16:40
    _same_bits(build_exogenous(config("2017-07-01"), gap),
               scn.shared_exogenous(config("2017-07-01"), gap))
    with pytest.raises(Exception) as alone:
        build_exogenous(config("2017-01-01"), gap)
    with pytest.raises(type(alone.value)) as together:
        scn.shared_exogenous(config("2017-01-01"), gap)
    assert str(together.value) == str(alone.value)
    assert scn.shared_inputs_held()["stretches"] == 0


def _fresh_row(task: sv.OutageTask, weather: pd.DataFrame, monkeypatch) -> dict:
    with monkeypatch.context() as m:
        m.setattr(sv, "shared_exogenous", build_exogenous)
        return sv.run_outage(task, weather)


def test_the_rows_with_shared_inputs_are_the_rows_without(year, monkeypatch):
    """Tasks of both controllers and two sizes, from midnight and off it and past the
    year's end (the PV of the other size and the warm-up of a window shared by two
    tasks), resolved and run as a study does (the size's and controller's layers once,
    the inputs shared) and each alone (resolved whole, its own inputs): the same scenario,
    key and row, every metric (but the machine's times)."""
    spec = sv.SurvivalSpec(sizes=(A, F), max_days=1, start_every_h=61)
    base = res.study_base(spec.base)
    digest = res.weather_sha256(year)
    tasks = sv.make_tasks(spec, base, year, digest)
    assert len({t.key for t in tasks}) == len(tasks)  # size, start, controller: all apart
    n = len(sv.outage_starts(year, 61))
    # make_tasks' order: size, start, controller
    by = {(t.size.name, t.controller, (i // 2) % n): t for i, t in enumerate(tasks)}
    chosen = [by[("A", "baseline", 0)], by[("A", "baseline", 1)], by[("A", "mpc", n - 1)],
              by[("F", "baseline", n - 1)], by[("F", "baseline", 0)]]
    assert [pd.Timestamp(t.start).hour for t in chosen] == [0, 13, 11, 11, 0]
    monkeypatch.setattr(scn, "SHARE_AFTER", 0)  # shared from the first task on
    scn.clear_shared_inputs()
    padded = []
    for t in chosen:
        start = pd.Timestamp(t.start)
        alone, invalid = scn.scenario_or_error(base, t.controller, system=t.size,
                                               options=[res.window_layer(start, t.days)])
        assert alone is not None and not invalid
        assert to_toml(alone.config) == to_toml(t.scenario.config)
        assert alone.layers == t.scenario.layers
        assert res.task_key(to_toml(alone.config), t.controller, digest) == t.key
        shared = sv.run_outage(t, year)
        fresh = _fresh_row(dataclasses.replace(t, scenario=alone), year, monkeypatch)
        assert shared["status"] == fresh["status"] == "ok", (shared["error"], fresh["error"])
        assert set(shared) == set(fresh)
        for name in set(shared) - set(WALL_CLOCK_COLUMNS):
            a, b = shared[name], fresh[name]
            assert a == b or (a != a and b != b), (t.start, t.controller, name, a, b)
        padded.append(shared["weather_padded"])
    assert padded == [False, False, True, True, False]  # the last start runs into 2018
    # what decides the result is in the key: another weather, another key for every task
    few = dataclasses.replace(spec, max_starts=2)
    assert not {t.key for t in sv.make_tasks(few, base, year, digest)} & {
        t.key for t in sv.make_tasks(few, base, year, "another weather")}
    held = scn.shared_inputs_held()
    assert (held["stretches"], held["pv"]) == (1, 2)
