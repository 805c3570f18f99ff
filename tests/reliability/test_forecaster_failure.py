"""A forecaster that fails (``[faults] forecaster_failure_rate``) in the closed loop: the
steps that fail are exactly the seeded ones, each takes the supervisor's safe default with
its reason recorded, every other step is the MPC's, and the run completes. (The live
service over a broker: tests/service/test_service_faults.py.)"""

from __future__ import annotations

import pandas as pd
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import make_controller, resolve
from resilient_hems.exogenous import build_exogenous
from resilient_hems.forecast.factory import make_forecaster
from resilient_hems.messages import Observation
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.faults import (
    FORECASTER_FAILURE_MESSAGE,
    FailingForecaster,
    forecaster_failures,
)
from resilient_hems.sim.loop import forecaster_of, run_closed_loop
from resilient_hems.sim.record import Col

DAY = ScenarioConfig().updated(simulation={"days": 1.0})
RATE = 0.1


@pytest.fixture(scope="module")
def exo():
    return build_exogenous(DAY)


def _cfg(seed: int, rate: float = RATE) -> ScenarioConfig:
    return DAY.updated(faults={"forecaster_failure_rate": rate, "seed": seed})


def test_the_failing_steps_are_the_seeded_ones_each_a_safe_default(exo):
    cfg = _cfg(seed=3)
    ts = run_closed_loop(cfg, make_controller(resolve(cfg, "mpc")), exo)
    steps = exo.times[:exo.n_steps]
    seeded = forecaster_failures(cfg.faults, exo.times)
    assert len(ts) == exo.n_steps, "the run completed"
    failed = ts[Col.STEP_ERROR.value] != ""
    assert set(ts.index[failed]) == seeded & set(steps)
    assert 5 <= failed.sum() <= 28  # 10 % of 144 = 14.4
    assert (ts.loc[failed, Col.STEP_ERROR.value]
            == f"forecast: RuntimeError: {FORECASTER_FAILURE_MESSAGE}").all()
    assert (ts.loc[failed, Col.SOURCE.value] == "safe_default").all()
    assert (ts.loc[failed, Col.SOLVE_STATUS.value] == "step failed").all()
    assert ts.loc[failed, Col.FORECAST_PV_1H_WH.value].isna().all(), "no forecast recorded"
    assert (ts.loc[~failed, Col.SOURCE.value] == "mpc").all()
    m = run_metrics(ts, 600, 0.0, 4.0)
    assert m["failed_steps"] == failed.sum()


def test_the_steps_are_the_seed_s_alone(exo):
    """Another seed fails other steps; the rate 0 fails none and wraps nothing; other
    faults on (or not) do not move the failures."""
    a = forecaster_failures(_cfg(seed=3).faults, exo.times)
    assert a == forecaster_failures(_cfg(seed=3).faults, exo.times)
    assert a != forecaster_failures(_cfg(seed=4).faults, exo.times)
    with_noise = DAY.updated(faults={"forecaster_failure_rate": RATE, "seed": 3,
                                     "sensor_noise_c": 0.2, "forecast_gap_rate": 0.1})
    assert forecaster_failures(with_noise.faults, exo.times) == a
    assert not forecaster_failures(_cfg(seed=3, rate=0.0).faults, exo.times)
    assert not _cfg(seed=3, rate=0.0).faults.active and _cfg(seed=3).faults.active
    assert not isinstance(forecaster_of(_cfg(seed=3, rate=0.0), exo), FailingForecaster)


def test_a_failing_step_s_forecast_is_made_then_dropped(exo):
    """The wrapped forecaster forecasts every step, a failing one too, so that its own
    state goes on as without the fault; the step gets the exception, not the forecast."""
    calls: list[pd.Timestamp] = []
    inner = make_forecaster(DAY, exo)

    class Counting:
        def forecast(self, now, observation):
            calls.append(now)
            return inner.forecast(now, observation)

    t0, t1 = exo.times[0], exo.times[1]
    failing = FailingForecaster(Counting(), frozenset({t0}))
    obs = Observation(time=t0, t_fr_c=3.0, e_bat_wh=1000.0)
    with pytest.raises(RuntimeError, match="forecaster_failure_rate"):
        failing.forecast(t0, obs)
    assert len(failing.forecast(t1, obs)) > 0
    assert calls == [t0, t1]
