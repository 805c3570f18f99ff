"""The results table: the paper's values only where given, every degraded step counted,
the food verdicts in words."""

from __future__ import annotations

from resilient_hems.report.tables import markdown, results_rows

RUN = {"fridge_violation_h_per_day": 0.5, "fridge_not_served_h_per_day": 0.25,
       "secondary_not_served_pct": 40.0, "solve_time_s_median": 0.02, "solve_time_s_p95": 0.03,
       "solve_time_s_max": 0.05, "previous_plan_steps": 2, "fallback_steps": 1,
       "safe_default_steps": 0, "estimated_state_steps": 3, "food_safe_usda": False,
       "food_unsafe_since_usda": "2017-09-12T03:10:00-05:00", "food_safe_cdc": True,
       "food_cdc_open_at_end": True, "fridge_violation_h_per_day_over_8_days": 0.4}


def test_rows_without_the_paper():
    cols, rows = results_rows({"mpc": RUN}, None)
    assert "paper" not in cols and "over 8 days" not in cols
    row = dict(zip(cols, rows[0], strict=True))
    assert row["degraded steps"] == "previous_plan 2, fallback 1, estimated state 3"
    assert row["food safe (USDA)"] == "no, 09-12 03:10"
    assert row["food safe (CDC)"] == "safe so far"
    assert row["solve ms p50 / p95"] == "20.0 / 30.0"


def test_rows_beside_the_paper_table():
    paper = {"mpc": {"fridge_violation_h_per_day": 0.0416, "secondary_not_served_pct": 48.63}}
    cols, rows = results_rows({"mpc": RUN, "other": RUN}, paper)
    assert cols.count("paper") == 2 and "over 8 days" in cols
    first, second = (dict(zip(cols, r, strict=False)) for r in rows)
    assert rows[0][2:4] == ["0.0416", "0.4000"] and rows[0][6] == "48.63"
    assert rows[1][2] == "" and rows[1][6] == ""
    assert first["run"] == "mpc" and second["run"] == "other"
    text = markdown(cols, rows)
    assert text.count("\n") == 4 and text.startswith("| run |")


def test_degraded_sources_have_one_definition_the_loops_enum():
    """The degraded column counts the sources ``messages`` declares, not a copy of them as
    strings (issue 18, item 15)."""
    from resilient_hems import messages
    from resilient_hems.report import tables

    assert tables.DEGRADED_SOURCES is messages.DEGRADED_SOURCES
    assert all(isinstance(s, messages.DecisionSource) for s in messages.DEGRADED_SOURCES)
    counts = {f"{s}_steps": i + 1 for i, s in enumerate(messages.DEGRADED_SOURCES)}
    cols, rows = results_rows({"mpc": {**RUN, **counts, "estimated_state_steps": 0}}, None)
    got = dict(zip(cols, rows[0], strict=True))["degraded steps"]
    assert got == ", ".join(f"{s.value} {i + 1}" for i, s in enumerate(messages.DEGRADED_SOURCES))


def test_a_run_without_a_verdict_reads_unknown_never_safe():
    """A summary that holds no verdict (an older or a failed run) must not read as safe
    (issue 18, item 11: missing data errs towards "unsafe" or "unknown")."""
    bare = {k: v for k, v in RUN.items() if not k.startswith("food_")}
    cols, rows = results_rows({"mpc": bare}, None)
    row = dict(zip(cols, rows[0], strict=True))
    assert row["food safe (USDA)"] == "unknown"
    assert row["food safe (CDC)"] == "unknown"
