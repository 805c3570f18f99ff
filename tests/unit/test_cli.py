"""The command line as a user meets it: outputs, files, exit codes, no tracebacks."""

from __future__ import annotations

import json
import re
import tomllib

import pytest
import typer
from typer.testing import CliRunner

from resilient_hems.cli import app
from resilient_hems.config import ScenarioConfig, to_toml

runner = CliRunner()


def test_config_show_is_valid_toml_with_the_paper_defaults():
    res = runner.invoke(app, ["config", "show"])
    assert res.exit_code == 0
    data = tomllib.loads(res.stdout)
    assert data["battery"]["capacity_wh"] == 5400.0
    assert data["loads"]["secondary"][1]["name"] == "fans"


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ("[battery]\ncapacity_wh = -3\n", "battery.capacity_wh = -3"),
        ("[battery]\nmin_energy_wh = 6000.0\n", "must be below capacity_wh"),
        ("[fridge]\nt_low_c = 5.0\nt_high_c = 4.0\n", "must be below t_high_c"),
        ("[controler]\nweights = 'paper'\n", "controler"),
        ("[weather]\npath = 'no/such/file.csv'\n", "no/such/file.csv"),
        ("[forecast]\nkind = 'crystal_ball'\n", "forecast.kind = \"crystal_ball\""),
        ("[forecast]\npv_error_pct = -10\n", "forecast.pv_error_pct = -10"),
        ("[forecast]\nseed = 1.5\n", "forecast.seed = 1.5"),
        ("[estimator]\nkind = 'oracle'\n", "estimator.kind = \"oracle\""),
        ("[estimator]\nfridge_sensor = 'no'\n", "estimator.fridge_sensor = \"no\""),
        ("[estimator]\nfridge_process_sd_c = nan\n", "estimator.fridge_process_sd_c = nan"),
        ("[controller]\nrobust = 'very'\n", "controller.robust = \"very\""),
        ("[faults]\ndoor_openings_per_day = 1e9\n", "faults.door_openings_per_day"),
    ],
)
def test_bad_input_gives_one_message_and_exit_2(tmp_path, toml, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    res = runner.invoke(app, ["simulate", "--config", str(cfg), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert needle in res.output
    assert "Traceback" not in res.output


def test_a_value_the_toml_sets_that_a_variant_or_an_option_replaces_is_one_note(tmp_path):
    """The issue's example: ``--controller mpc_paper`` replaced the user's ``weights``
    silently; the run's metrics record how its scenario was resolved."""
    cfg = tmp_path / "mine.toml"
    cfg.write_text('[controller]\nweights = "priority"\n[faults]\nseed = 7\n'
                   "[simulation]\ndays = 0.25\n")
    out = tmp_path / "o"
    res = runner.invoke(app, ["simulate", "--config", str(cfg), "--controller", "mpc_paper",
                              "--inject", "seed=3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    notes = [" ".join(line.split()) for line in res.stderr.splitlines()
             if line.startswith("note:")]
    assert notes == [
        'note: controller mpc_paper sets controller.weights = "paper" over the '
        'configuration\'s "priority"',
        "note: the command line sets faults.seed = 3 over the configuration's 7"]
    marker = json.loads((out / "metrics_mpc_paper.json").read_text())
    layers = marker["provenance"]["layers"]
    assert [layer["source"] for layer in layers] == [
        "defaults", "the configuration", "controller mpc_paper", "the command line"]
    assert layers[1]["sets"] == {"controller.weights": "priority", "faults.seed": 7,
                                 "simulation.days": 0.25}
    assert layers[3]["sets"] == {"faults.seed": 3}
    resolved = tomllib.loads(marker["config_toml"])
    assert (resolved["controller"]["weights"], resolved["faults"]["seed"]) == ("paper", 3)


def test_unknown_controller_is_rejected():
    from resilient_hems.control.factory import VARIANTS

    res = runner.invoke(app, ["simulate", "--controller", "fuzzy"])
    assert res.exit_code == 2
    assert f"choose one of {', '.join(VARIANTS)}" in " ".join(res.output.split())
    assert "Traceback" not in res.output


def test_simulate_help_lists_every_registered_controller():
    """The help is the registry, not a list typed beside it (issue 18)."""
    from resilient_hems.control.factory import VARIANTS

    res = runner.invoke(app, ["simulate", "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    words = set(re.findall(r"[\w]+", res.output))
    assert not [name for name in VARIANTS if name not in words]


def test_masters_is_its_own_command_and_size_is_gone():
    """Masters' procedure is ``hems masters``: ``hems size`` was one letter from
    ``hems sizing``, a different command (issue 18); no alias is kept."""
    res = runner.invoke(app, ["masters", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["panels_parallel"] == 3
    gone = runner.invoke(app, ["size", "--json"])
    assert gone.exit_code == 2
    assert "No such command" in gone.output
    commands = typer.main.get_command(app).commands
    assert {"masters", "sizing"} <= set(commands) and "size" not in commands


def test_reproduce_one_day_writes_everything_and_resumes(tmp_path):
    cfg = tmp_path / "day.toml"
    cfg.write_text(to_toml(ScenarioConfig().updated(simulation={"days": 1.0})))
    out = tmp_path / "rep"
    args = ["reproduce", "--config", str(cfg), "--out", str(out), "--workers", "1"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    for name in ("baseline", "mpc", "mpc_lossless", "mpc_paper"):
        for key in ("fridge_violation_h_per_day", "fridge_not_served_h_per_day",
                    "secondary_not_served_pct"):
            assert key in summary[name]
        assert (out / f"timeseries_{name}.csv").exists()
    for fig in ("fig3_secondary_demand", "fig6_violation", "inputs",
                "fig5_fridge_battery_mpc", "fig5_secondary_baseline"):
        assert (out / f"{fig}.png").stat().st_size > 10_000
    # one day is not the paper's week: its Table I is not shown beside ours
    assert "7.1250" not in res.stdout and "1 days" in res.stdout
    assert not list(out.glob(".*.tmp"))
    # a rerun after a crash that lost one run reuses the finished ones and recomputes the
    # lost one to identical numbers
    kept = (out / "timeseries_baseline.csv").stat().st_mtime_ns
    (out / "metrics_mpc.json").unlink()
    res2 = runner.invoke(app, args)
    assert res2.exit_code == 0, res2.output
    assert _results(json.loads((out / "summary.json").read_text())) == _results(summary)
    assert (out / "timeseries_baseline.csv").stat().st_mtime_ns == kept
    assert (out / "metrics_mpc.json").exists()


def _results(summary: dict) -> dict:
    """Everything but wall-clock timings, which are measurements of the machine."""
    return {
        name: {k: v for k, v in m.items() if not k.startswith("solve_time_s")}
        for name, m in summary.items()
    }


def test_progress_in_a_log_is_plain_lines_throttled_with_time_left(capsys, monkeypatch):
    """Where stderr is not a terminal rich draws no bar: a line at the first update, then
    at most one per interval, always one at the end, with the time left from the rate of
    the work done in this run (work found done counts for nothing)."""
    from resilient_hems.cli import common

    clock = iter([0.0, 0.0, 10.0, 40.0, 41.0, 80.0])
    monkeypatch.setattr(common.time, "monotonic", lambda: next(clock))
    report = common.log_progress("windows", every_s=30.0)  # created at t = 0
    report(10, 110)  # t = 0: 10 found done
    report(20, 110)  # t = 10: throttled
    report(40, 110)  # t = 40: 30 done in 40 s -> 70 left take ~93 s
    report(50, 110)  # t = 41: throttled
    report(110, 110)  # t = 80: the end, always
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["windows: 10/110 (9 %), 0 s",
                     "windows: 40/110 (36 %), 40 s, about 93 s left",
                     "windows: 110/110 (100 %), 80 s"]


def test_kernels_says_which_kernels_run_and_where() -> None:
    from pathlib import Path

    from resilient_hems.control.mpc.dp import passes

    res = runner.invoke(app, ["kernels"])
    assert res.exit_code == 0, res.output
    lines = dict(line.split(": ", 1) for line in res.stdout.splitlines())
    assert lines["kernels"] == "the C extension, built with the package"
    module = Path(lines["module"])
    assert module.parent == Path(passes.__file__).parent
    assert module.name.startswith("_ckernels.") and module.suffix in (".so", ".pyd")
    assert lines["entry points"] == ("reachable_rows, backward_2d, forward_2d, backward_1d, "
                                     "forward_1d, rollout")


NO_C = ("import sys; sys.modules['resilient_hems.control.mpc.dp._ckernels'] = None; "
        "from resilient_hems.cli import main; main()")


@pytest.mark.parametrize(("env", "rc", "needle"), [
    ({"HEMS_KERNELS": "jit"}, 0, "kernels: numba's JIT, chosen by HEMS_KERNELS=jit"),
    ({"NO_C": "1"}, 0, "kernels: numba's JIT: its C extension is not built (pip install -e ."),
    ({"NO_C": "1", "HEMS_KERNELS": "aot"}, 2,
     "error: the DP kernels cannot run compiled ahead of time: its C extension is not built"),
    ({"HEMS_KERNELS": "fast"}, 2, "error: HEMS_KERNELS must be 'aot' or 'jit', got 'fast'"),
])
def test_kernels_that_cannot_run_in_c_are_told_in_a_line(env, rc, needle) -> None:
    import os
    import subprocess
    import sys

    args = ["-c", NO_C, "kernels"] if env.pop("NO_C", None) else ["-m", "resilient_hems.cli",
                                                                   "kernels"]
    base = {k: v for k, v in os.environ.items() if k != "HEMS_KERNELS"}
    out = subprocess.run([sys.executable, *args], env={**base, "COLUMNS": "300", **env},
                         capture_output=True, text=True)
    text = out.stdout + out.stderr
    assert out.returncode == rc, text
    assert needle in " ".join(text.split()), text
    assert "Traceback" not in text
    if rc == 2:
        assert len([ln for ln in text.splitlines() if ln.strip()]) == 1, text


@pytest.mark.parametrize("command", [["study", "forecast-error"], ["study", "sensing"],
                                     ["resilience"], ["survival"]])
def test_an_unknown_controller_of_a_study_is_one_line_before_anything_runs(tmp_path, command):
    out = tmp_path / "o"
    res = runner.invoke(app, [*command, "--out", str(out), "--controllers", "mpc,mpc_typo"])
    assert res.exit_code == 2, res.output
    assert "--controllers 'mpc,mpc_typo': unknown mpc_typo; choose from baseline" in " ".join(
        res.output.split())
    assert "Traceback" not in res.output and not out.exists()
