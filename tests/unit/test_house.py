"""Unit tests of the Cui et al. 2019 RC house model against independent expectations."""

from __future__ import annotations

import importlib.resources

import numpy as np
import pandas as pd
import pvlib
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from resilient_hems.config import HouseConfig, ScenarioConfig, SiteConfig
from resilient_hems.exogenous import build_exogenous
from resilient_hems.models.house import (
    INPUT_NAMES,
    STATE_NAMES,
    HouseModel,
    IndoorResponse,
    continuous_matrices,
    discretise,
    house_geometry,
    house_inputs,
    house_states,
    indoor_from_state,
    indoor_temperature,
    inputs_from_weather,
    simulate,
    steady_state,
)

SITE = SiteConfig()
# Round, hand-chosen values (with infiltration) so the hand-built system is easy to check.
HAND = HouseConfig(
    r_wall_c_per_w=0.01,
    r_attic_c_per_w=0.02,
    r_roof_c_per_w=0.002,
    r_internal_mass_c_per_w=0.004,
    r_window_c_per_w=0.025,
    c_wall_j_per_c=1.0e7,
    c_air_j_per_c=5.0e6,
    c_attic_j_per_c=1.0e6,
    c_internal_mass_j_per_c=2.0e7,
    c1_internal=0.5,
    c2_ac=0.8,
    c3_solar=0.2,
    infiltration_w_per_c=30.0,
)


def _hand_steady_state(p: HouseConfig, u: np.ndarray) -> np.ndarray:
    """Heat balances [W] of the four nodes written out from the equations: M x = rhs."""
    t_am, t_sw, t_sr, q_int, q_sol, q_ac = u
    rw, ra, rr = p.r_wall_c_per_w, p.r_attic_c_per_w, p.r_roof_c_per_w
    rim, rwin, ua = p.r_internal_mass_c_per_w, p.r_window_c_per_w, p.infiltration_w_per_c
    m = np.array(
        [
            [-4 / rw, 2 / rw, 0, 0],
            [2 / rw, -(2 / rw + 1 / ra + 1 / rim + 1 / rwin + ua), 1 / ra, 1 / rim],
            [0, 1 / ra, -(1 / ra + 1 / rr), 0],
            [0, 1 / rim, 0, -1 / rim],
        ]
    )
    rhs = -np.array(
        [
            2 / rw * t_sw,
            t_am / rwin + ua * t_am + p.c1_internal * q_int + p.c2_ac * q_ac,
            t_sr / rr,
            p.c3_solar * q_sol,
        ]
    )
    return np.linalg.solve(m, rhs)


def _weather(start: str, days: float, dni: float, temp: float = 30.0) -> pd.DataFrame:
    idx = pd.date_range(start, periods=round(days * 144), freq="10min", tz="Etc/GMT+5")
    n = len(idx)
    return pd.DataFrame(
        {"ghi": dni, "dni": np.full(n, dni), "temp_air": temp, "wind_speed": 2.0}, index=idx
    )


def test_names_and_shapes() -> None:
    a, b = continuous_matrices(HouseConfig())
    assert a.shape == (4, 4) and b.shape == (4, 6)
    assert len(STATE_NAMES) == 4 and len(INPUT_NAMES) == 6


def test_steady_state_matches_hand_system_and_simulation_converges() -> None:
    u = np.array([31.0, 45.0, 60.0, 625.0, 800.0, 0.0])
    a, b = continuous_matrices(HAND)
    x_ss = steady_state(a, b, u)
    assert_allclose(x_ss, _hand_steady_state(HAND, u), rtol=1e-12)
    ad, bd = discretise(a, b, 600.0)
    x = simulate(ad, bd, np.full(4, 10.0), np.tile(u, (144 * 60, 1)))  # 60 days
    assert x.shape == (144 * 60 + 1, 4)
    assert_allclose(x[0], 10.0)
    assert_allclose(x[-1], x_ss, atol=1e-6)


@pytest.mark.parametrize("p", [HouseConfig(), HAND])
def test_no_sun_rise_over_ambient(p: HouseConfig) -> None:
    t_am = 27.0
    u = house_inputs(_weather("2017-09-11", 1, dni=0.0, temp=t_am), p, 29.65, -82.32, 600)
    assert_allclose(u[:, :3], t_am)  # sol-air = ambient without sun
    assert_allclose(u[:, 3], 625.0)
    assert_allclose(u[:, 4:], 0.0)
    rw, ra, rr = p.r_wall_c_per_w, p.r_attic_c_per_w, p.r_roof_c_per_w
    g_total = 1 / p.r_window_c_per_w + 1 / rw + 1 / (ra + rr) + p.infiltration_w_per_c
    t_in = t_am + p.c1_internal * 625.0 / g_total
    expected = [(t_in + t_am) / 2, t_in, t_am + (t_in - t_am) * rr / (ra + rr), t_in]
    a, b = continuous_matrices(p)
    assert_allclose(steady_state(a, b, u[0]), expected, rtol=1e-12)
    ad, bd = discretise(a, b, 600.0)
    x = simulate(ad, bd, np.full(4, t_am), np.tile(u[0], (144 * 60, 1)))
    assert_allclose(x[-1], expected, atol=1e-6)


def test_scalar_discretisation() -> None:
    tau, b, dt = 3600.0, 2.5, 600.0
    ad, bd = discretise(np.array([[-1 / tau]]), np.array([[b]]), dt)
    assert_allclose(ad, [[np.exp(-dt / tau)]], rtol=1e-13)
    assert_allclose(bd, [[tau * (1 - np.exp(-dt / tau)) * b]], rtol=1e-12)


def test_house_discretisation_matches_ode_integration() -> None:
    dt = 600.0
    a, b = continuous_matrices(HouseConfig())
    ad, bd = discretise(a, b, dt)
    assert_allclose(ad, expm(a * dt), rtol=1e-12)
    x0 = np.array([28.0, 26.0, 35.0, 25.0])
    u = np.array([32.0, 48.0, 70.0, 625.0, 900.0, 0.0])
    sol = solve_ivp(lambda _t, x: a @ x + b @ u, (0, dt), x0, rtol=1e-10, atol=1e-10)
    assert_allclose(simulate(ad, bd, x0, u[None, :])[1], sol.y[:, -1], atol=1e-7)


def test_solar_geometry() -> None:
    p, dni = HouseConfig(), 800.0
    w = _weather("2017-09-15", 1, dni=dni)  # constant DNI, even at night: must be masked
    u = house_inputs(w, p, SITE.latitude_deg, SITE.longitude_deg, 600)
    sun = pvlib.solarposition.get_solarposition(
        w.index + pd.Timedelta(minutes=5), SITE.latitude_deg, SITE.longitude_deg
    )
    zen = np.radians(sun["apparent_zenith"].to_numpy())
    az = np.radians(sun["azimuth"].to_numpy())
    h_c = 11.4 + 5.7 * 2.0
    # Noon: vertical surface facing azimuth s has cos(theta) = sin(zen) cos(az - s).
    k = int(np.argmin(zen))
    cos_s, cos_e, cos_w, cos_n = (
        np.sin(zen[k]) * np.cos(az[k] - np.radians(s)) for s in (180, 90, 270, 0)
    )
    assert cos_s > 0.3 and cos_n < 0  # sun on the south window, none on the north
    cosines = np.clip([cos_s, cos_e, cos_w, cos_n], 0, None)
    assert_allclose(u[k, 4], dni * p.shgc * p.window_area_m2 * cosines.sum(), rtol=1e-6)
    assert u[k, 4] > 0.9 * dni * p.shgc * p.window_area_m2 * cos_s
    assert_allclose(u[k, 1] - u[k, 0], p.absorptance * cosines.mean() * dni / h_c, rtol=1e-6)
    # Night: no solar gain, sol-air temperatures equal ambient.
    night = zen >= np.pi / 2
    assert night.sum() > 50
    assert_allclose(u[night, 4], 0.0)
    assert_allclose(u[night, 1], u[night, 0])
    assert_allclose(u[night, 2], u[night, 0])
    # Flat roof: F_r = cos(zenith) by day.
    f_r = (u[:, 2] - u[:, 0]) * h_c / (p.absorptance * dni)
    assert_allclose(f_r[~night], np.cos(zen[~night]), rtol=1e-9, atol=1e-12)


@pytest.fixture(scope="module")
def irma() -> pd.DataFrame:
    path = (
        importlib.resources.files("resilient_hems")
        / "data"
        / "gainesville_irma_2017-09-11_8days_10min.csv.gz"
    )
    with importlib.resources.as_file(path) as f:
        return pd.read_csv(f, parse_dates=["time"], index_col="time")


def test_indoor_temperature_on_irma_week(irma: pd.DataFrame) -> None:
    args = (SITE.latitude_deg, SITE.longitude_deg, 600)
    t_in = indoor_temperature(irma, HouseConfig(), *args)
    assert t_in.shape == (len(irma),)
    assert np.isfinite(t_in).all()
    assert t_in.min() > 20.0 and t_in.max() < 40.0
    t_in_14 = indoor_temperature(irma, HouseConfig(warmup_days=14), *args)
    assert abs(t_in_14[0] - t_in[0]) < 0.3


def test_indoor_temperature_constant_weather_is_constant() -> None:
    p, t_am = HouseConfig(), 25.0
    t_in = indoor_temperature(_weather("2017-09-11", 2, dni=0.0, temp=t_am), p, 29.65, -82.32, 600)
    g = 1 / p.r_window_c_per_w + 1 / p.r_wall_c_per_w + 1 / (p.r_attic_c_per_w + p.r_roof_c_per_w)
    assert_allclose(t_in, t_am + p.c1_internal * 625.0 / g, rtol=1e-10)


def test_missing_column_rejected() -> None:
    w = _weather("2017-09-11", 1, dni=0.0).drop(columns="dni")
    with pytest.raises(ValueError, match="dni"):
        house_inputs(w, HouseConfig(), 29.65, -82.32, 600)


# --- step by step from a state -----------------------------------------------------------


def _reference_house_inputs(weather, p, latitude_deg, longitude_deg, step_s):
    """``house_inputs`` as it was before the geometry was split from the weather (a copy of
    its formula, operation for operation): the reference the split must equal bit for bit."""
    times = weather.index + pd.Timedelta(seconds=step_s / 2)
    sun = pvlib.solarposition.get_solarposition(times, latitude_deg, longitude_deg)
    zen = sun["apparent_zenith"].to_numpy()
    up = zen < 90.0
    cos_facade = np.stack(
        [np.cos(np.radians(pvlib.irradiance.aoi(90.0, az, zen, sun["azimuth"].to_numpy())))
         for az in (180.0, 90.0, 270.0, 0.0)], axis=1)
    cos_facade = np.where(up[:, None], np.clip(cos_facade, 0.0, None), 0.0)
    dni = np.clip(weather["dni"].to_numpy(dtype=float), 0.0, None)
    t_am = weather["temp_air"].to_numpy(dtype=float)
    h_c = 11.4 + 5.7 * weather["wind_speed"].to_numpy(dtype=float)
    f_w = cos_facade.mean(axis=1)
    f_r = np.where(up, np.clip(np.cos(np.radians(zen)), 0.0, None), 0.0)
    u = np.zeros((len(weather), 6))
    u[:, 0] = t_am
    u[:, 1] = t_am + p.absorptance * f_w * dni / h_c
    u[:, 2] = t_am + p.absorptance * f_r * dni / h_c
    u[:, 3] = p.n_people * p.gain_per_person_w + p.appliance_gain_w
    u[:, 4] = dni * p.shgc * p.window_area_m2 * cos_facade.sum(axis=1)
    return u


def _reference_indoor_temperature(weather, p, latitude_deg, longitude_deg, step_s):
    """``indoor_temperature`` as it was (steady state of the first day, warm-up, run)."""
    u = _reference_house_inputs(weather, p, latitude_deg, longitude_deg, step_s)
    a, b = continuous_matrices(p)
    ad, bd = discretise(a, b, step_s)
    first_day = u[:round(86400 / step_s)]
    x0 = steady_state(a, b, first_day.mean(axis=0))
    n_warm = p.warmup_days * round(86400 / step_s)
    if n_warm:
        x0 = simulate(ad, bd, x0, np.resize(first_day, (n_warm, 6)))[-1]
    return simulate(ad, bd, x0, u)[:-1, 1]


OTHER = HouseConfig(absorptance=0.6, shgc=0.5, window_area_m2=4.0, infiltration_w_per_c=30.0,
                    warmup_days=2)


@pytest.mark.parametrize("p", [HouseConfig(), OTHER])
def test_split_inputs_and_indoor_temperature_are_bit_identical_to_the_batch_formula(
        irma: pd.DataFrame, p: HouseConfig) -> None:
    args = (p, SITE.latitude_deg, SITE.longitude_deg, 600)
    want = _reference_house_inputs(irma, *args)
    assert np.array_equal(house_inputs(irma, *args), want)
    # any slice of the steps from the run's geometry: the same rows, bit for bit
    geometry = house_geometry(irma.index, SITE.latitude_deg, SITE.longitude_deg, 600)
    part = slice(300, 450)
    got = inputs_from_weather(geometry[part], p, irma["dni"].to_numpy()[part],
                              irma["temp_air"].to_numpy()[part],
                              irma["wind_speed"].to_numpy()[part])
    assert np.array_equal(got, want[part])
    assert np.array_equal(indoor_temperature(irma, *args),
                          _reference_indoor_temperature(irma, *args))


def test_house_states_and_stepping_from_a_state_reproduce_the_batch_run(irma) -> None:
    p, model = HouseConfig(), HouseModel.of(HouseConfig(), 600)
    assert np.array_equal(model.ad, discretise(*continuous_matrices(p), 600.0)[0])
    u, x = house_states(irma, model, SITE.latitude_deg, SITE.longitude_deg)
    t_in = indoor_temperature(irma, p, SITE.latitude_deg, SITE.longitude_deg, 600)
    assert u.shape == (len(irma), 6) and x.shape == (len(irma) + 1, 4)
    assert np.array_equal(x[:-1, 1], t_in)
    response = IndoorResponse.of(model)
    for k in (0, 37, 500, len(irma) - 144, len(irma) - 20):
        n = min(144, len(irma) - k)
        stepped = indoor_from_state(model, x[k], u[k:k + n])
        assert stepped[0] == t_in[k]
        assert_allclose(stepped, t_in[k:k + n], rtol=0, atol=1e-9)
        assert_allclose(response(x[k], u[k:k + n]), t_in[k:k + n], rtol=0, atol=1e-9)


@pytest.mark.parametrize("block", [1, 7, 72])
def test_indoor_response_is_the_recursion_from_any_state(block: int) -> None:
    rng = np.random.default_rng(3)
    model = HouseModel.of(HAND, 600)
    response = IndoorResponse.of(model, block)
    for n in (1, 2, block - 1, block, block + 1, 3 * block + 5, 300):
        if n < 1:
            continue
        x0 = rng.uniform(10, 40, 4)
        u = np.column_stack([rng.uniform(20, 35, n), rng.uniform(20, 60, n),
                             rng.uniform(20, 80, n), rng.uniform(0, 800, n),
                             rng.uniform(0, 2000, n), np.zeros(n)])
        by_hand = [x0[1]]  # the state stepped one step at a time with Ad and Bd
        x = x0
        for i in range(n - 1):
            x = model.ad @ x + model.bd @ u[i]
            by_hand.append(x[1])
        assert_allclose(indoor_from_state(model, x0, u), by_hand, rtol=1e-13)
        got = response(x0, u)
        assert got[0] == x0[1]  # element 0: the indoor air temperature of the state now
        assert_allclose(got, by_hand, rtol=0, atol=1e-9)


def test_constant_inputs_from_the_steady_state_stay_there() -> None:
    u = np.array([31.0, 45.0, 60.0, 625.0, 800.0, 0.0])
    model = HouseModel.of(HAND, 600)
    x_ss = _hand_steady_state(HAND, u)  # worked out from the heat balances, not the model
    inputs = np.tile(u, (300, 1))
    assert_allclose(indoor_from_state(model, x_ss, inputs), x_ss[1], rtol=1e-11)
    assert_allclose(IndoorResponse.of(model)(x_ss, inputs), x_ss[1], rtol=1e-11)


def test_exogenous_holds_the_states_geometry_and_clear_sky_of_its_run() -> None:
    cfg = ScenarioConfig().updated(simulation={"days": 1})
    exo = build_exogenous(cfg)
    site, step = cfg.site, cfg.simulation.step_s
    n = len(exo.times)
    assert exo.house_state_c.shape == (n, 4) and len(exo.house_geometry) == n
    assert np.array_equal(exo.house_state_c[:, 1], exo.t_house_c)
    assert np.array_equal(exo.t_house_c, indoor_temperature(
        exo.weather, cfg.house, site.latitude_deg, site.longitude_deg, step))
    model = HouseModel.of(cfg.house, step)
    assert exo.house.p == cfg.house and exo.house.step_s == step
    assert np.array_equal(exo.house.ad, model.ad) and np.array_equal(exo.house.bd, model.bd)
    geometry = house_geometry(exo.times, site.latitude_deg, site.longitude_deg, step)
    for name in ("f_w", "f_r", "aperture"):
        assert np.array_equal(getattr(exo.house_geometry, name), getattr(geometry, name))
    sky = pvlib.location.Location(site.latitude_deg, site.longitude_deg, altitude=site.altitude_m
                                  ).get_clearsky(exo.times + pd.Timedelta(seconds=step / 2))
    assert_allclose(exo.dni_clearsky_w_m2, sky["dni"].to_numpy(), rtol=1e-12)
    assert exo.dni_clearsky_w_m2.max() > 700 and exo.dni_clearsky_w_m2.min() == 0
