"""The MPC's robust option (``control.robust``): the PV forecast lowered lead by lead by its
own recent relative RMSE; untouched where the forecast has made no error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.robust import PVErrorDerating
from resilient_hems.studies.scenario import resolve_scenario, run_scenario


def test_a_forecast_twice_the_truth_at_lead_0_is_halved_there_only():
    """Truth 10, 20, 30, 40 at steps 0-3; each step's forecast says twice the truth for its
    own step (lead 0) and the truth for the next (lead 1)."""
    d = PVErrorDerating(horizon=2, memory_steps=1e12, z=0.5)
    truth = [10.0, 20.0, 30.0, 40.0, 50.0]
    for k in range(4):
        d.score(truth[k - 1] if k else math.nan)
        fc = np.array([2 * truth[k], truth[k + 1]])
        d.record(fc)
        out = d.lower(fc)
    # scored: lead 0 said 20, 40, 60 for 10, 20, 30 (r = 1); lead 1 said 20, 30 for 20, 30
    np.testing.assert_allclose(d.relative_rmse(), [1.0, 0.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out, [80.0 * (1 - 0.5 * 1.0), 50.0], rtol=0, atol=1e-12)


def test_forgetting_weighs_recent_errors_more():
    d = PVErrorDerating(horizon=1, memory_steps=1.0, z=1.0)
    d.record(np.array([20.0]))
    d.score(10.0)  # error 10 on truth 10
    d.record(np.array([10.0]))
    d.score(10.0)  # exact
    keep = math.exp(-1.0)
    want = math.sqrt(keep * 100.0 / (keep * 100.0 + 100.0))
    assert d.relative_rmse()[0] == pytest.approx(want, rel=1e-12)


def test_no_error_seen_means_the_forecast_is_passed_as_it_is():
    d = PVErrorDerating(horizon=2, memory_steps=10.0, z=2.0)
    fc = np.array([5.0, 7.0])
    d.record(fc)
    assert d.lower(fc) is fc


def test_with_the_perfect_forecast_the_robust_mpc_is_the_mpc():
    cfg = ScenarioConfig().updated(simulation={"days": 1.0})
    plain = run_scenario(resolve_scenario(cfg, "mpc")).timeseries
    robust = run_scenario(resolve_scenario(cfg, "mpc_robust")).timeseries
    for col in ("cmd_u_fr", "cmd_u_s", "cmd_charge", "cmd_rate", "t_fr_next_c", "e_bat_next_wh"):
        np.testing.assert_array_equal(plain[col].to_numpy(), robust[col].to_numpy())


def test_the_safe_default_judges_the_compressor_on_the_forecast_without_the_margin():
    """A fridge without a reading (the prior, 3.9 degC) and a battery at its floor: only
    PV can run the compressor. The robust option has learnt that lead 0 is off by 100 %,
    which lowers the plan's PV to nothing; the safe default must still see the 200 Wh."""
    import pandas as pd

    from resilient_hems.config import SupervisorConfig
    from resilient_hems.control.baseline import BaselineController
    from resilient_hems.control.mpc.problem import controller_model
    from resilient_hems.control.supervisor import Supervisor
    from resilient_hems.messages import (
        DecisionSource,
        Forecast,
        Observation,
        StateEstimate,
        StateSource,
    )

    cfg = ScenarioConfig().updated(simulation={"days": 1.0})
    model = controller_model(cfg)
    robust = PVErrorDerating(horizon=144, memory_steps=1e12, z=1.0)
    robust.record(np.full(144, 200.0))
    robust.score(100.0)  # said 200, was 100: r_0 = 1, so the plan's PV at lead 0 is 0
    sup = Supervisor(inner=BaselineController(model), model=model, horizon=144,
                     steps_per_day=144, limits=SupervisorConfig(), robust=robust)
    sunny = Forecast(np.full(144, 200.0), np.full(144, 30.0), np.zeros(144))
    t = pd.Timestamp("2017-09-11 12:00", tz="-05:00")
    obs = Observation(time=t, t_fr_c=float("nan"), e_bat_wh=model.battery.e_lo_wh)
    est = StateEstimate(3.9, 2.0, model.battery.e_lo_wh, 0.0, StateSource.PRIOR,
                        StateSource.MEASURED)
    d = sup.decide(obs, sunny, est)
    assert d.source is DecisionSource.SAFE_DEFAULT
    assert d.command.u_fr == 1  # 200 Wh of PV run the 46 Wh the compressor draws
