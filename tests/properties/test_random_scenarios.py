"""Random valid scenarios and weather: the closed loop always completes, every step gets a
binary command, and the plant invariants hold over the whole run."""

from __future__ import annotations

import numpy as np
import pandas as pd
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.factory import make_controller, resolve
from resilient_hems.exogenous import build_exogenous
from resilient_hems.sim.loop import run_closed_loop

STEPS = 24  # 4 h of simulation keeps each example fast


def _weather(seed: int, n: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    times = pd.date_range("2017-09-11", periods=n, freq="10min", tz="-05:00")
    hour = times.hour + times.minute / 60
    sun = np.clip(np.sin((hour - 6) / 12 * np.pi), 0, None)
    clouds = rng.uniform(0.1, 1.0, n)
    return pd.DataFrame(
        {
            "ghi": 1000 * sun * clouds,
            "dni": 850 * sun * clouds,
            "temp_air": rng.uniform(15, 35) + 5 * sun,
            "wind_speed": rng.uniform(0, 8, n),
        },
        index=pd.Index(times, name="time"),
    )


scenarios = st.fixed_dictionaries(
    {
        "battery": st.fixed_dictionaries(
            {
                "capacity_wh": st.floats(1500, 20000),
                "initial_energy_wh": st.floats(0, 1),  # as a fraction, mapped below
                "eta_charge": st.floats(0.7, 1.0),
                "eta_discharge": st.floats(0.7, 1.0),
            }
        ),
        "pv": st.fixed_dictionaries({"n_panels": st.integers(0, 8)}),
        "fridge": st.fixed_dictionaries(
            {"initial_temp_c": st.floats(0.5, 8.0), "rated_power_w": st.floats(100, 400)}
        ),
        "controller": st.fixed_dictionaries(
            {
                "horizon_steps": st.integers(6, 72),
                "weights": st.sampled_from(["paper", "priority"]),
                "controller_model": st.sampled_from(["paper", "loss_aware"]),
            }
        ),
        "simulation": st.fixed_dictionaries(
            {"shortfall": st.sampled_from(["brownout", "shed_secondary"])}
        ),
        "faults": st.fixed_dictionaries(
            {
                "solver_failure_rate": st.sampled_from([0.0, 0.3]),
                "sensor_dropout_rate": st.sampled_from([0.0, 0.2]),
                "seed": st.integers(0, 100),
            }
        ),
    }
)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=scenarios, weather_seed=st.integers(0, 1000), kind=st.sampled_from(["mpc",
                                                                                 "baseline"]))
def test_random_scenario_runs_and_keeps_the_invariants(data, weather_seed, kind):
    b = data["battery"]
    lo = 0.2 * b["capacity_wh"]
    b["min_energy_wh"] = lo
    # min(): lo + 1.0 * (cap - lo) can round to one ulp above cap
    b["initial_energy_wh"] = min(lo + b["initial_energy_wh"] * (b["capacity_wh"] - lo),
                                 b["capacity_wh"])
    data["simulation"]["days"] = STEPS / 144
    cfg = ScenarioConfig().updated(**data)
    weather = _weather(weather_seed, STEPS + cfg.controller.horizon_steps)
    exo = build_exogenous(cfg, weather)
    ts = run_closed_loop(cfg, make_controller(resolve(cfg, kind)), exo)
    assert len(ts) == STEPS
    for col in ("cmd_u_fr", "cmd_u_s", "plant_fridge_on", "plant_secondary_on"):
        assert set(ts[col].unique()) <= {0, 1}
    e = ts["e_bat_next_wh"]
    assert ((e >= lo - 1e-7) & (e <= b["capacity_wh"] + 1e-7)).all()
    balance = ts["plant_pv_used_wh"] + ts["plant_discharge_wh"] - ts["plant_house_load_wh"]
    np.testing.assert_allclose(balance, ts["plant_charge_wh"], atol=1e-7)
