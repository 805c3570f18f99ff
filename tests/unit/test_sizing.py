"""The sizing study: the cost claim on hand-made rows, the charge-limit metrics by hand,
sizing.json's schema and the reuse of finished runs on a one-day scenario, the same sized
scenarios as the year study's, and the command line's refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from resilient_hems.cli import app
from resilient_hems.config import ScenarioConfig, load_config
from resilient_hems.studies import resilience, sizing
from resilient_hems.studies.sizing import (
    ROW_METRICS,
    claim_lines,
    cost_claim,
    run_derived_metrics,
    run_sizing,
    sizing_runs,
)
from resilient_hems.systems import PAPER_SIZES

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _row(size: str, cost: float, controller: str, not_served: float, violation: float
         ) -> dict:
    return {"size": size, "cost_usd": cost, "controller": controller,
            "fridge_not_served_h_per_day": not_served, "fridge_violation_h_per_day": violation}


ROWS = [
    _row("A", 1100, "mpc", 0.2, 0.05),
    _row("A", 1100, "baseline", 6.0, 12.0),
    _row("B", 1200, "baseline", 3.0, 10.0),
    _row("C", 1900, "baseline", 0.2, 9.0),  # equal to the MPC's: "at most" counts it
    _row("D", 2000, "baseline", 0.1, 8.5),
]


def test_claim_finds_the_cheapest_size_that_is_good_enough():
    claim = cost_claim(ROWS)
    ns = claim["fridge_not_served_h_per_day"]
    assert (ns["reached"], ns["size"], ns["cost_usd"], ns["value"]) == (True, "C", 1900, 0.2)
    assert ns["cost_ratio"] == pytest.approx(1900 / 1100)  # 1.727
    assert (ns["best_size"], ns["best_value"]) == ("D", 0.1)
    v = claim["fridge_violation_h_per_day"]
    assert (v["reached"], v["size"], v["cost_ratio"]) == (False, None, None)
    assert v["largest_cost_ratio_studied"] == pytest.approx(2000 / 1100)
    assert (v["best_size"], v["best_value"]) == ("D", 8.5)
    lines = claim_lines(claim)
    assert "cost ratio 1.73" in lines[0]
    assert "above 1.82" in lines[1]


def test_claim_without_its_reference_says_so():
    claim = cost_claim([r for r in ROWS if r["controller"] == "baseline"])
    assert claim == {"available": False,
                     "reason": "needs the rows of mpc on A and of baseline"}
    assert claim_lines(claim)[0].startswith("claim not computed")


def test_claim_ties_in_cost_keep_the_study_order():
    rows = [_row("A", 1100, "mpc", 1.0, 1.0), _row("X", 1500, "baseline", 0.5, 0.5),
            _row("Y", 1500, "baseline", 0.0, 0.0)]
    assert cost_claim(rows)["fridge_not_served_h_per_day"]["size"] == "X"


def test_sizing_and_resilience_build_the_same_systems():
    # issue 18, item 14: hems resilience dropped the scenario's battery-limit reading, so
    # the per-step example gave other battery limits there than in hems sizing
    cfg = load_config(EXAMPLES / "battery_limits_per_step.toml")
    runs = {r.size: r.config for r in sizing_runs(cfg, PAPER_SIZES, ("baseline",))}
    spec = resilience.ResilienceSpec(cfg, tuple(PAPER_SIZES.values()), ("baseline",),
                                     days=7, every_days=365)
    # the tasks need the weather only for the year and the UTC offset of the window starts
    year = pd.DataFrame({"ghi": [0.0]}, index=pd.DatetimeIndex(
        [pd.Timestamp("2017-01-01T00:00:00-05:00")]))
    base = resilience.study_base(spec.base)
    tasks = {t.size.name: t.config for t in resilience.make_tasks(spec, base, year, "w")}
    assert set(tasks) == set(runs) == set("ABCDEF")
    # the studies differ in their period and weather file only
    sections = set(ScenarioConfig.model_fields) - {"simulation", "weather"}
    for name, system in PAPER_SIZES.items():
        for section in sections:
            assert getattr(tasks[name], section) == getattr(runs[name], section), (name,
                                                                                   section)
        battery = runs[name].battery
        assert battery.rate_basis.value == "energy_per_step_wh"
        assert battery.charge_limit == pytest.approx(810.0 * system.strings)
        assert battery.discharge_wh_per_step(600) == pytest.approx(844.5 * system.strings)


def test_charge_limit_metrics_by_hand():
    cfg = ScenarioConfig()  # 810 W x 600 s = 135 Wh per step normal limit
    ts = pd.DataFrame({
        "plant_charge_wh": [135.0, 200.0, 100.0, 135.0, 0.0, 270.0],
        "plant_pv_spilled_wh": [10.0, 0.0, 5.0, 0.0, 7.0, 3.0],
        "cmd_rate": [1.0, 2.0, 1.0, 1.0, 0.0, 2.0],
        "fridge_energy_wh": [41.0, 0.0, 41.0, 0.0, 0.0, 41.0],
    })
    m = run_derived_metrics(ts, cfg)
    assert m["normal_charge_limit_wh_per_step"] == pytest.approx(135.0)
    assert m["charge_above_normal_limit_steps"] == 2  # 200 and 270 Wh
    # spilled at the cap: step 0 (135 of 135, 10 Wh) and step 5 (270 of 270, 3 Wh); step 2
    # is below the cap (a full battery or less surplus), step 4 charges nothing
    assert m["pv_spilled_at_charge_limit_wh"] == pytest.approx(13.0)
    # 123 Wh in 6 steps of 10 min = 1 h = 1/24 day
    assert m["fridge_energy_wh_per_day"] == pytest.approx(123.0 * 24)


ONE_DAY = ScenarioConfig().updated(simulation={"days": 1.0})
TWO = {k: PAPER_SIZES[k] for k in ("A", "F")}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("sizing")
    return out, run_sizing(ONE_DAY, out, TWO, workers=2)


def test_sizing_json_schema(study):
    out, result = study
    on_disk = json.loads((out / "sizing.json").read_text())
    assert on_disk == json.loads(json.dumps(result))
    assert set(on_disk) == {"scenario", "rows", "claim"}
    rows = on_disk["rows"]
    assert [(r["size"], r["controller"]) for r in rows] == [
        ("A", "baseline"), ("A", "mpc"), ("F", "baseline"), ("F", "mpc")]
    for r in rows:
        assert set(r) == {"size", "panels", "batteries", "cost_usd", "controller",
                          *ROW_METRICS}
        assert r["primary_resiliency_h_per_day"] == pytest.approx(
            24 - r["fridge_not_served_h_per_day"])
        assert isinstance(r["food_safe_usda"], bool) and isinstance(r["fast_charge_steps"], int)
        assert r["days"] == 1.0
    assert (rows[2]["panels"], rows[2]["batteries"], rows[2]["cost_usd"]) == (6, 4, 2200)
    assert on_disk["claim"]["available"] is True
    assert on_disk["claim"]["reference"] == {"size": "A", "controller": "mpc",
                                             "cost_usd": 1100}
    assert on_disk["scenario"]["days"] == 1.0
    for name in ("sizing.md", "fig8_resiliency_vs_cost.png", "config.toml",
                 "provenance.json"):
        assert (out / name).stat().st_size > 0
    table = [line for line in (out / "sizing.md").read_text().splitlines()
             if line.startswith("| ") and not line.startswith("| size")]
    assert [line.split(" | ")[0] for line in table] == ["| A", "| A", "| F", "| F"]


def test_finished_runs_are_reused_and_a_changed_one_is_not(study, monkeypatch):
    out, first = study
    calls = []

    def counted(run, weather=None, **kw):
        calls.append((run.config.pv.n_panels, run.name))
        return real(run, weather, **kw)

    real = sizing.run_scenario
    monkeypatch.setattr(sizing, "run_scenario", counted)
    again = run_sizing(ONE_DAY, out, TWO, workers=1)
    assert calls == []
    assert again["rows"] == first["rows"]
    # a marker of another configuration (a hand-edited one here) is not reused
    marker = out / "runs" / "F_baseline.json"
    done = json.loads(marker.read_text())
    marker.write_text(json.dumps({**done, "config_toml": done["config_toml"] + "# edited\n"}))
    run_sizing(ONE_DAY, out, TWO, workers=1)
    assert calls == [(6, "baseline")]
    # nor one without its time series
    (out / "runs" / "timeseries_A_baseline.csv").unlink()
    calls.clear()
    run_sizing(ONE_DAY, out, TWO, workers=1)
    assert calls == [(3, "baseline")]


def test_a_bad_choice_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="unknown controller 'fuzzy'"):
        run_sizing(ONE_DAY, tmp_path, TWO, controllers=("fuzzy",))
    with pytest.raises(ValueError, match="no system size"):
        run_sizing(ONE_DAY, tmp_path, {})
    assert not list(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.parametrize(("args", "needle"), [
    (["--sizes", "A,G"], "--sizes: 'G' is not known; choose from A, B, C, D, E, F"),
    (["--sizes", "A,A"], "--sizes: a name is given twice"),
    (["--sizes", ","], "--sizes: no name given"),
    (["--controllers", "baseline,fuzzy"], "--controllers: 'fuzzy' is not known"),
])
def test_cli_bad_option_exit_2(tmp_path, args, needle):
    res = CliRunner().invoke(app, ["sizing", "--out", str(tmp_path / "o"), *args])
    assert res.exit_code == 2
    assert needle in res.output
    assert "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_cli_out_that_is_a_file_is_one_line(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    res = CliRunner().invoke(app, ["sizing", "--out", str(afile), "--sizes", "A"])
    assert res.exit_code == 2
    assert res.output.count("error:") == 1 and "is a file, not a folder" in res.output
    assert "Traceback" not in res.output


def test_a_row_without_a_food_verdict_reads_unknown_never_safe():
    """A run whose metrics hold no verdict is "unknown" in the table (issue 18, item 11),
    as the results table says it; before, its food columns were empty."""
    row = {**dict.fromkeys(sizing.ROW_METRICS), "size": "A", "panels": 3, "batteries": 2,
           "cost_usd": 1100.0, "controller": "mpc"}
    cols, rows = sizing.table_rows([row])
    got = dict(zip(cols, rows[0], strict=True))
    assert got["food USDA (unsafe from)"] == "unknown"
    assert got["food CDC (unsafe from)"] == "unknown"
