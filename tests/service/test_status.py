"""The status page (SERVICE.md, "The status page"): served read-only from a real service log
of a closed-loop run, it says what the log's frame says (checked against numbers computed
here from the frame, the food verdicts by ``metrics.run_metrics``), escapes what it shows,
waits for a log that is not there yet, follows the log as it grows, draws its plot once a
step, never calls food safe on missing data, and renders in headless Chromium.

The Chromium test needs Debian's ``chromium`` (``bash scripts/install.sh`` installs it; the
test fails, saying so, where it is missing). It keeps its screenshot of the page as a test
artifact in ``$HEMS_TEST_ARTIFACTS/status_page.png`` when that variable names a folder (CI
uploads it), else in ``tests/artifacts/status_page.png`` (git ignores ``tests/artifacts/``),
overwritten by each run.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from resilient_hems.config import ScenarioConfig, to_toml
from resilient_hems.control.factory import make_controller
from resilient_hems.exogenous import build_exogenous
from resilient_hems.metrics import run_metrics
from resilient_hems.service.log import FILENAME, MISSED_ERROR, SavedPlan, ServiceLog
from resilient_hems.service.status import (
    LogView,
    StatusServer,
    food_status,
    render_html,
    start_status_server,
    status_data,
    status_of,
)
from resilient_hems.sim.loop import run_closed_loop
from resilient_hems.sim.record import Col
from resilient_hems.studies.scenario import resolve_scenario

STEP_S = 600
HOSTILE = "house/state: <script>alert('x')</script> & \"quoted\" is not JSON"
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]
CHROMIUM_TIMEOUT_S = 60


def _plan(time: pd.Timestamp, frame: pd.DataFrame, n: int = 144) -> dict:
    """A plan of SERVICE.md's form for the step at ``time``, from the run's last state."""
    k = np.arange(n)
    e0 = float(frame[Col.E_BAT_NEXT_WH.value].iloc[-1])
    return {"time": time.isoformat(), "step_s": STEP_S, "mode": "outage", "source": "mpc",
            "t_fr_c": list(2.0 + 1.5 * np.sin(k / 6.0)),
            "e_bat_wh": list(e0 - 4.0 * k + 250.0 * np.clip(np.sin((k - 30) / 20.0), 0, None)),
            "u_fr": [int(x) for x in k % 6 < 2], "u_s": [int(x) for x in (k // 20) % 2],
            "gamma": [0.0] * n}


@pytest.fixture(scope="module")
def state(tmp_path_factory) -> Path:
    """A service log of 12 h of a closed loop run by the MPC with injected solver failures
    (fallback steps) and sensor dropouts (steps planned on the estimate), its band up to
    4.5 degC (so the fridge is above 40 F for a while), a plan saved after its last step,
    the scenario as ``hems serve`` keeps it and two events, one of them hostile; closed."""
    folder = tmp_path_factory.mktemp("state")
    cfg = ScenarioConfig().updated(
        simulation={"days": 0.5}, fridge={"t_high_c": 4.5},
        faults={"solver_failure_rate": 0.2, "sensor_dropout_rate": 0.2, "seed": 3})
    scenario = resolve_scenario(cfg, "mpc")
    frame = run_closed_loop(scenario.config, make_controller(scenario.run),
                            build_exogenous(scenario.config), sink=ServiceLog(folder))
    with ServiceLog(folder) as log:
        last = frame.index[-1]
        log.event(last - pd.Timedelta(hours=1), "reconnect", "broker back after 3 s")
        log.event(last, "rejected", HOSTILE)
        log.save_plan(last, _plan(last, frame))
        log.state_set("scenario_toml", to_toml(cfg))
    return folder


@pytest.fixture(scope="module")
def frame(state) -> pd.DataFrame:
    with ServiceLog(state) as log:
        return log.frame()


@pytest.fixture(scope="module")
def server(state) -> Iterator[StatusServer]:
    s = start_status_server(state)
    yield s
    s.close()


@pytest.fixture
def own_state(state, tmp_path) -> Path:
    """A copy of the log that a test may write to."""
    folder = tmp_path / "state"
    shutil.copytree(state, folder)
    return folder


def _get(url: str, method: str = "GET") -> tuple[int, dict[str, str], bytes]:
    request = urllib.request.Request(url, method=method)
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def _json(server: StatusServer) -> dict:
    status, headers, body = _get(server.url + "status.json")
    assert status == 200 and headers["Content-Type"] == "application/json"
    return json.loads(body)


def _next_step(folder: Path, frame: pd.DataFrame) -> pd.Timestamp:
    """Log one more step (the last record again, one step on) as the service would."""
    time = frame.index[-1] + pd.Timedelta(seconds=STEP_S)
    with ServiceLog(folder) as log:
        log.append(time, tuple(frame.iloc[-1]))
    return time


def _verdict(safe: bool) -> str:
    return "safe" if safe else "unsafe"


def test_the_json_says_what_the_frame_says(server, frame, state):
    before = hashlib.sha256((state / FILENAME).read_bytes()).hexdigest()
    data = _json(server)
    last = frame.iloc[-1]
    assert data["status"] == "running"
    assert data["mode"] == {"value": "outage", "from": "plan"}
    assert data["grid"]["value"] == "down"
    assert data["last_step"]["time"] == frame.index[-1].isoformat()
    assert data["steps"] == len(frame) == 72
    assert data["fridge_temperature_c"] == {
        "value": float(last[Col.MEASURED_T_FR_C.value]), "from": "measured"}
    assert data["battery_energy_wh"] == {
        "value": float(last[Col.MEASURED_E_BAT_WH.value]), "from": "measured"}
    assert data["band_c"] == {"low": 0.0, "high": 4.5, "from": "log"}
    # food safety: the metrics' verdicts of the same frame (a closed loop: nothing unknown)
    metrics = run_metrics(frame, STEP_S, 0.0, 4.5)
    assert metrics["food_total_above_usda_h"] > 0
    food = data["food_safety"]
    assert food["pending"] is None and food["steps"] == len(frame)
    for rule, total in (("usda", "food_total_above_usda_h"),
                        ("cdc", "food_total_without_power_h")):
        assert food[rule]["verdict"] == _verdict(metrics[f"food_safe_{rule}"])
        assert food[rule]["total_h"] == metrics[total]
        assert food[rule]["unsafe_since"] == metrics[f"food_unsafe_since_{rule}"]
        assert food[rule]["unknown"] == 0
    # fallbacks: the steps the MPC's fresh plan did not command, newest first
    sources = frame[Col.SOURCE.value].astype(str)
    fallbacks = frame[~sources.isin(["mpc", "baseline"])]
    assert len(fallbacks) > 0 and data["fallback_steps"] == len(fallbacks)
    assert [f["time"] for f in data["fallbacks"]] == [
        t.isoformat() for t in fallbacks.index[::-1][:10]]
    assert [e["kind"] for e in data["events"]] == ["rejected", "reconnect"]
    assert data["events"][0]["text"] == HOSTILE
    # the plan: its states at the end of each step, the circuits per step
    plan = data["plan"]
    assert plan["horizon"] == 144 and plan["times"][0] == (
        frame.index[-1] + pd.Timedelta(seconds=STEP_S)).isoformat()
    assert plan["u_fr"][:3] == [1.0, 1.0, 0.0]
    # measured readings over the last 24 h (all 12 h of this run); NaN is null
    history = data["history"]
    assert len(history["times"]) == len(frame)
    measured = frame[Col.MEASURED_T_FR_C.value]
    assert measured.isna().any()
    assert history["measured_t_fr_c"] == [None if np.isnan(v) else v for v in measured]
    # the same data as the pure function; the server wrote nothing
    with ServiceLog(state) as log:
        assert json.loads(json.dumps(status_data(log))) == data
    assert hashlib.sha256((state / FILENAME).read_bytes()).hexdigest() == before


def test_the_page_shows_the_data_and_escapes_every_text(server, frame):
    status, headers, body = _get(server.url)
    assert status == 200 and headers["Content-Type"] == "text/html; charset=utf-8"
    page = body.decode()
    assert '<meta http-equiv="refresh" content="5">' in page
    assert "<script" not in page
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt; &amp; &quot;quoted&quot;" in page
    assert 'id="mode" class="tag mode-outage">outage<' in page
    assert f"{frame[Col.MEASURED_T_FR_C.value].iloc[-1]:.1f} °C" in page
    assert '<img src="/plot.png"' in page
    assert "USDA: safe so far" in page and "CDC: safe so far" in page


def test_a_missing_log_gives_the_waiting_page_then_the_log(tmp_path, state):
    folder = tmp_path / "state"
    with start_status_server(folder) as s:
        status, _, body = _get(s.url)
        assert status == 200 and "waiting for the first step" in body.decode()
        assert _json(s) == {"status": "waiting", "message": "waiting for the first step"}
        status, _, png = _get(s.url + "plot.png")
        assert status == 200 and png.startswith(b"\x89PNG\r\n\x1a\n")
        assert not folder.exists()  # read-only: no log made
        shutil.copytree(state, folder)  # the service started: its steps are there
        assert _json(s)["status"] == "running"
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / FILENAME).write_text("<b>not a database</b>")
    with start_status_server(broken) as s:
        status, _, body = _get(s.url)
        assert status == 500 and b"not a database" in body and b"<b>" not in body
    empty = tmp_path / "empty"
    ServiceLog(empty).close()  # a log without a step yet
    with start_status_server(empty) as s:
        assert _json(s)["status"] == "waiting"
        status, _, body = _get(s.url)
        assert status == 200 and "waiting for the first step" in body.decode()


def test_the_page_follows_the_log_and_draws_the_plot_once_a_step(own_state, frame):
    with start_status_server(own_state) as s:
        first = _get(s.url + "plot.png")
        assert first[0] == 200 and first[1]["Content-Type"] == "image/png"
        assert first[2].startswith(b"\x89PNG\r\n\x1a\n")
        for _ in range(3):
            assert _get(s.url + "plot.png")[2] == first[2]
            assert _get(s.url)[0] == 200
        assert s.plot_renders == 1
        time = _next_step(own_state, frame)
        assert _json(s)["last_step"]["time"] == time.isoformat()
        second = _get(s.url + "plot.png")[2]
        assert second != first[2] and _get(s.url + "plot.png")[2] == second
        assert s.plot_renders == 2


def test_other_paths_are_404_and_only_get_and_head_are_served(server):
    for path in ("nope", "status.json/x", "plot.png.bak", "../hems.sqlite"):
        status, _, body = _get(server.url + path)
        assert status == 404, path
        assert b"<script" not in body
    status, headers, body = _get(server.url, "HEAD")
    assert status == 200 and body == b"" and int(headers["Content-Length"]) > 1000
    status, headers, _ = _get(server.url + "status.json", "POST")
    assert status == 405 and headers["Allow"] == "GET, HEAD"
    assert _get(server.url + "?refresh=1")[0] == 200  # a query string is no other page


def _view(frame: pd.DataFrame) -> LogView:
    return LogView(frame, pd.DataFrame({"time": [], "kind": [], "text": []}), None, None, None)


def test_food_is_never_safe_on_missing_temperatures(frame):
    """NaN temperatures count as warm (as in the metrics): a verdict that fails so is
    ``unknown`` while the rule would hold were they cool, ``unsafe`` when it fails either
    way, and ``safe`` only where it holds with every unknown counted warm."""
    t0, t1 = Col.T_FR_C.value, Col.T_FR_NEXT_C.value
    gap = frame.copy()
    gap.iloc[10:28, [gap.columns.get_loc(t0), gap.columns.get_loc(t1)]] = np.nan  # 3 h
    usda = food_status(gap, STEP_S)["usda"]
    assert usda["verdict"] == "unknown" and usda["unknown"] == 18
    worst = run_metrics(gap.fillna({t0: 99.0, t1: 99.0}), STEP_S, 0.0, 4.0)  # NaN as warm
    assert not worst["food_safe_usda"]
    assert usda["unsafe_since"] == worst["food_unsafe_since_usda"]
    assert usda["total_h"] == worst["food_total_above_usda_h"]
    warm = gap.copy()
    warm.iloc[40:55, [warm.columns.get_loc(t0), warm.columns.get_loc(t1)]] = 9.0  # 2.5 h
    assert food_status(warm, STEP_S)["usda"]["verdict"] == "unsafe"
    blind = frame.copy()
    blind[[t0, t1]] = np.nan
    assert food_status(blind, STEP_S)["usda"]["verdict"] == "unknown"
    short = frame.copy()
    short.iloc[10, short.columns.get_loc(t1)] = np.nan  # 10 min: safe even if it was warm
    base = food_status(frame, STEP_S)["usda"]
    assert base["verdict"] == "safe" and frame[t1].iloc[10] <= 4.0
    usda = food_status(short, STEP_S)["usda"]
    assert usda["verdict"] == "safe" and usda["unknown"] == 1
    assert usda["total_h"] == pytest.approx(base["total_h"] + 1 / 6)
    # unknown power (a house that does not report it) is without power
    unpowered = frame.copy()
    unpowered[Col.PLANT_FRIDGE_POWER_AVAILABLE.value] = -1
    cdc = food_status(unpowered, STEP_S)["cdc"]
    assert cdc["verdict"] == "unknown" and cdc["unknown"] == len(frame)
    assert cdc["total_h"] == 12.0
    # nothing finished: unknown, not the metrics' "an empty run is safe"
    for empty in (frame.iloc[:0], frame.iloc[:1].assign(**{t1: np.nan})):
        verdicts = food_status(empty, STEP_S)
        assert verdicts["usda"]["verdict"] == verdicts["cdc"]["verdict"] == "unknown"
    assert status_of(_view(blind))["food_safety"]["usda"]["verdict"] == "unknown"


def test_a_warm_spell_fails_at_the_metrics_time_and_a_running_step_waits(frame, own_state):
    warm = frame.copy()
    cols = [warm.columns.get_loc(Col.T_FR_C.value), warm.columns.get_loc(Col.T_FR_NEXT_C.value)]
    warm.iloc[20:40, cols] = 7.5
    data = status_of(_view(warm))
    metrics = run_metrics(warm, STEP_S, 0.0, 4.0)
    assert not metrics["food_safe_usda"]
    assert data["food_safety"]["usda"]["verdict"] == "unsafe"
    assert data["food_safety"]["usda"]["unsafe_since"] == metrics["food_unsafe_since_usda"]
    assert "USDA: unsafe" in render_html(data)
    # the service's newest step, its outcome not yet there, is left out until it is
    running = _next_step(own_state, frame)
    with ServiceLog(own_state) as log:
        log.append_missed([running + pd.Timedelta(seconds=STEP_S)])
        missed = log.frame()
    food = food_status(missed, STEP_S)
    assert food["pending"] is None and food["usda"]["unknown"] == 1  # missed: counted warm
    pending = missed.iloc[:-1].copy()
    pending.iloc[-1, pending.columns.get_loc(Col.T_FR_NEXT_C.value)] = np.nan
    food = food_status(pending, STEP_S)
    assert food["pending"] == running.isoformat() and food["through"] == running.isoformat()
    assert food["steps"] == len(frame) and food["usda"]["verdict"] == "safe"
    assert missed[Col.STEP_ERROR.value].iloc[-1] == MISSED_ERROR


def test_a_storm_watch_is_the_plans_mode_with_the_grid_up(frame):
    """The plan's ``storm watch`` (the grid up, an outage within the horizon) is shown as
    such, the grid up; a tag class without the space."""
    plan = SavedPlan(frame.index[-1], {**_plan(frame.index[-1], frame), "mode": "storm watch"})
    data = status_of(LogView(frame, _view(frame).events, plan, None, None))
    assert data["mode"] == {"value": "storm watch", "from": "plan"}
    assert data["grid"] == {"value": "up", "from": "plan mode"}
    assert 'id="mode" class="tag mode-storm-watch">storm watch<' in render_html(data)


def test_steps_in_normal_mode_are_no_fallbacks(frame):
    """A step of the supervisor's normal mode (the grid up) is what the house should do
    then: not listed among the fallbacks."""
    normal = frame.copy()
    normal[Col.SOURCE.value] = "normal"
    data = status_of(_view(normal))
    assert data["fallback_steps"] == 0 and data["fallbacks"] == []


def test_mode_from_the_grid_without_a_plan_and_the_estimate_labelled(frame):
    no_reading = frame.copy()
    no_reading.iloc[-1, no_reading.columns.get_loc(Col.MEASURED_T_FR_C.value)] = np.nan
    view = LogView(no_reading, _view(frame).events, None,
                   {"fridge": {"t_low_c": 1.0, "t_high_c": 5.0}}, "up")
    data = status_of(view)
    assert data["mode"] == {"value": "normal", "from": "grid"}
    assert data["fridge_temperature_c"] == {
        "value": float(frame[Col.EST_T_FR_C.value].iloc[-1]), "from": "estimate"}
    assert data["band_c"] == {"low": 1.0, "high": 5.0, "from": "log"}
    assert data["plan"] is None
    page = render_html(data)
    assert "estimate (no reading)" in page and "no plan" in page
    assert status_of(_view(frame))["mode"] == {"value": None, "from": None}


def _chromium(profile: Path, *args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("chromium is not installed: run `bash scripts/install.sh` (it installs "
                    "Debian's chromium)", pytrace=False)
    profile.mkdir()
    done = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=CHROMIUM_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-2000:]
    return done


def test_chromium_renders_the_page_and_a_screenshot_is_kept(server, frame, tmp_path):
    dom = _chromium(tmp_path / "dom", "--dump-dom", server.url).stdout
    assert 'id="mode" class="tag mode-outage">outage<' in dom
    assert f"{frame[Col.MEASURED_T_FR_C.value].iloc[-1]:.1f} °C" in dom
    assert '<img src="/plot.png"' in dom
    assert "<script" not in dom and "&lt;script&gt;" in dom
    folder = Path(os.environ.get("HEMS_TEST_ARTIFACTS") or ARTIFACTS)
    folder.mkdir(parents=True, exist_ok=True)
    shot = folder / "status_page.png"
    shot.unlink(missing_ok=True)
    _chromium(tmp_path / "shot", f"--screenshot={shot}", "--window-size=1280,1000",
              server.url)
    assert shot.read_bytes().startswith(b"\x89PNG\r\n\x1a\n") and shot.stat().st_size > 50_000
