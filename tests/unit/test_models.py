"""Component models against hand-computed numbers."""

import math

import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

from resilient_hems.config import BatteryConfig, FridgeConfig, LoadConfig, PVConfig, RateBasis
from resilient_hems.models.battery import charge_wh, discharge_wh, next_energy_wh
from resilient_hems.models.fridge import fridge_dynamics, next_temperature_c
from resilient_hems.models.loads import schedule_active, secondary_demand_w
from resilient_hems.models.pv import module_temperature_c, pv_energy_wh


def test_faiman_uses_u1_times_wind_not_the_printed_sum():
    p = PVConfig()
    # 800 / (25 + 6.84 * 2) = 800 / 38.68 = 20.6825 K above ambient
    assert_allclose(module_temperature_c(800.0, 30.0, 2.0, p), 30.0 + 800 / 38.68, rtol=1e-9)


def test_pv_energy_by_hand():
    p = PVConfig()
    # T_m = 30 + 20.6825 = 50.6825; derate = 1 - 0.0039 * 25.6825 = 0.899838
    # P = 3 * 285 * 0.8 * 0.899838 = 615.489 W; over 600 s: 102.5815 Wh
    e = pv_energy_wh(np.array([800.0]), np.array([30.0]), np.array([2.0]), p, 600)
    assert_allclose(e, [3 * 285 * 0.8 * (1 - 0.0039 * (50.6825335 - 25)) / 6], rtol=1e-6)
    assert_allclose(e, [102.5815], rtol=1e-5)


def test_pv_energy_is_zero_at_night_and_never_negative():
    e = pv_energy_wh(np.array([0.0, -3.0]), np.array([20.0, 20.0]), np.array([1.0, 1.0]),
                     PVConfig(), 600)
    assert_allclose(e, [0.0, 0.0])


def test_fridge_discretisation_matches_the_paper_formulas():
    p = FridgeConfig()
    dyn = fridge_dynamics(p, 600)
    tau = 8937.4 * 1.4749  # 13181.8 s
    a = math.exp(-600 / tau)
    assert_allclose(dyn.a, a)
    assert_allclose(dyn.a, 0.955503, rtol=1e-6)
    # B Q = -(1 - a) * R * COP * P = -(0.044497) * 1.4749 * 58.1 = -3.81303 degC
    assert_allclose(dyn.b_on_c, -(1 - a) * 1.4749 * 0.2324 * 250, rtol=1e-12)
    assert_allclose(dyn.b_on_c, -3.81303, rtol=1e-5)
    assert_allclose(dyn.d, 1 - a, rtol=1e-12)
    assert_allclose(dyn.energy_on_wh, 250 / 6)


def test_fridge_step_equals_the_exact_solution_of_the_ode():
    p = FridgeConfig()
    dyn = fridge_dynamics(p, 600)
    tau = p.capacitance_j_per_c * p.resistance_c_per_w
    q = p.cop * p.rated_power_w
    # dT/dt = (T_h - T)/tau - q/C; equilibrium T_eq = T_h - q R; T(t) = T_eq + (T0-T_eq)e^-t/tau
    t0, th = 2.0, 28.0
    t_eq = th - q * p.resistance_c_per_w
    exact = t_eq + (t0 - t_eq) * math.exp(-600 / tau)
    assert_allclose(next_temperature_c(t0, 1, th, dyn), exact, rtol=1e-12)
    # design note: +1.16 degC off, -2.65 degC on from 2 degC in a 28 degC house
    assert_allclose(next_temperature_c(2.0, 0, 28.0, dyn) - 2.0, 1.157, atol=1e-3)


def test_battery_bucket_and_limits():
    assert next_energy_wh(3000.0, 100.0, 0.0, 0.9, 0.9) == pytest.approx(3090.0)
    assert next_energy_wh(3000.0, 0.0, 90.0, 0.9, 0.9) == pytest.approx(2900.0)
    # charge limited by headroom / eta: (5400 - 5350) / 0.9 = 55.56
    assert charge_wh(200.0, 5350.0, 5400.0, 135.0, 0.9) == pytest.approx(50 / 0.9)
    assert charge_wh(200.0, 3000.0, 5400.0, 135.0, 0.9) == pytest.approx(135.0)
    # discharge limited by eta * (E - E_lo) = 0.9 * 20 = 18
    assert discharge_wh(100.0, 1100.0, 1080.0, 140.75, 0.9) == pytest.approx(18.0)
    assert next_energy_wh(1100.0, 0.0, 18.0, 0.9, 0.9) == pytest.approx(1080.0)


def test_rate_basis_readings():
    power = BatteryConfig()
    assert power.charge_wh_per_step(600) == pytest.approx(135.0)
    assert power.discharge_wh_per_step(600) == pytest.approx(140.75)
    energy = BatteryConfig(rate_basis=RateBasis.ENERGY_PER_STEP_WH)
    assert energy.charge_wh_per_step(600) == 810.0


def test_schedule_wraps_midnight():
    h = np.array([0.0, 8.99, 9.0, 12.0, 20.99, 21.0, 23.5])
    assert schedule_active(h, 21, 9).tolist() == [True, True, False, False, False, True, True]
    assert schedule_active(h, 18, 24).tolist() == [False] * 4 + [True] * 3


def test_paper_secondary_schedule_energy_per_day():
    times = pd.date_range("2017-09-11", periods=144, freq="10min", tz="-05:00")
    lights = LoadConfig(name="lights", count=6, power_w=8, start_hour=18, end_hour=24)
    fans = LoadConfig(name="fans", count=4, power_w=65, start_hour=21, end_hour=9)
    w = secondary_demand_w(times, [lights, fans])
    # 48 W x 6 h + 260 W x 12 h = 288 + 3120 = 3408 Wh/day
    assert w.sum() / 6 == pytest.approx(3408.0)
    assert w[0] == 260 and w[18 * 6] == 48 and w[21 * 6] == 308 and w[9 * 6] == 0
