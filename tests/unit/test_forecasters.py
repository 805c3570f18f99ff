"""The forecasters: persistence and clear sky read only what the house measured by now and
give the values worked out here by hand; the noisy forecast is the perfect one bit for bit
without error, and with error its RMSE, bias, lead growth, correlation and cloud events are
those specified, within sampling tolerances taken from the spread over seeds."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from resilient_hems.config import ForecastConfig, ForecastKind, ScenarioConfig
from resilient_hems.exogenous import build_exogenous
from resilient_hems.forecast.clearsky import ClearSkyForecaster
from resilient_hems.forecast.factory import make_forecaster
from resilient_hems.forecast.noisy import NoisyForecaster
from resilient_hems.forecast.perfect import PerfectForecaster
from resilient_hems.forecast.persistence import (
    PersistenceForecaster,
    persisted,
    pv_sky_index,
)
from resilient_hems.messages import Observation
from resilient_hems.models.house import house_states

CFG = ScenarioConfig().updated(simulation={"days": 3})
STEP = CFG.simulation.step_s
DAY = 86400 // STEP  # 144
H = CFG.controller.horizon_steps  # 144: one day
WIN = 12  # clearsky_index_h = 2 h of 10-min steps
SEEDS = range(200)
MODES = ("yesterday", "yesterday_scaled", "last_hour")


@pytest.fixture(scope="module")
def exo():
    """The bundled Irma week's first 3 days (plus a horizon): 576 steps from 2017-09-11
    00:00, no history before; day 1 is overcast (index about 0.2 at noon), days 2-3 clear."""
    return build_exogenous(CFG)


@pytest.fixture(scope="module")
def flat(exo):
    """A synthetic sky: 50 Wh of PV every step under a 100 Wh clear sky (index 0.5)."""
    n = len(exo.times)
    return replace(exo, pv_wh=np.full(n, 50.0), pv_clearsky_model_wh=np.full(n, 100.0),
                   pv_clearsky_wh=np.full(n, 125.0))


def at(forecaster, exo, k):
    """The forecast made at the start of step ``k``."""
    now = exo.times[k]
    return forecaster.forecast(now, Observation(now, np.nan, np.nan))


def persistence(exo, mode, horizon=H):
    return PersistenceForecaster(exo, horizon, STEP, ForecastConfig(persistence=mode))


def noisy(exo, **fields):
    return NoisyForecaster(exo, H, STEP, ForecastConfig(kind="noisy", **fields))


def index_by_hand(exo, k):
    """Measured over clear-sky PV of the 2 h before ``k``, clipped to [0, 1.2]; None where
    the clear sky there is under 1 Wh a step on average."""
    lo = max(0, k - WIN)
    clear = exo.pv_clearsky_model_wh[lo:k].sum()
    return None if clear < WIN else min(1.2, exo.pv_wh[lo:k].sum() / clear)


def held_index_by_hand(exo, k):
    """The last index that could be estimated at or before ``k``; 1 before any."""
    for back in range(k, -1, -1):
        if (index := index_by_hand(exo, back)) is not None:
            return index
    return 1.0


# --- persistence ---------------------------------------------------------------------------


def test_yesterday_is_the_pv_measured_the_day_before(exo):
    f = persistence(exo, "yesterday")
    for k in range(DAY, exo.n_steps, 7):
        assert np.array_equal(at(f, exo, k).pv_wh, exo.pv_wh[k - DAY:k]), k


def test_yesterday_past_a_day_goes_back_whole_days_to_the_past(exo):
    k, horizon = 300, 200
    fc = at(persistence(exo, "yesterday", horizon), exo, k)
    # steps 300..443 come from the day before (156..299); 444..499 from two days before,
    # since one day before (300..355) is not measured yet
    assert np.array_equal(fc.pv_wh, np.concatenate([exo.pv_wh[156:300], exo.pv_wh[156:212]]))


def test_persisted_readings_go_back_whole_days_from_the_last_one_measured(exo):
    t = exo.weather["temp_air"].to_numpy()
    # measured up to 299 (the outdoor readings at the start of step 300): as the PV above
    assert np.array_equal(persisted(t, 300, 200, DAY, latest=299),
                          np.concatenate([t[156:300], t[156:212]]))
    # measured up to 300: step 444 takes the reading of 300; 445..499 two days back
    assert np.array_equal(persisted(t, 300, 200, DAY, latest=300),
                          np.concatenate([t[156:300], [t[300]], t[157:212]]))
    # no day before yet (step 50): the last reading held until tomorrow's 00:00, then today
    assert np.array_equal(persisted(t, 50, H, DAY, latest=49),
                          np.concatenate([np.full(DAY - 50, t[49]), t[:50]]))
    with pytest.raises(ValueError, match="nothing measured"):
        persisted(t, 0, H, DAY, latest=-1)


def test_pv_sky_index_by_hand():
    pv = np.array([50.0, 130.0, -1.0, 5.0, 0.5, np.nan, 0.0])
    clear = np.array([100.0, 100.0, 100.0, 0.0, 0.9, 100.0, 1.0])
    assert np.array_equal(pv_sky_index(pv, clear), [0.5, 1.2, 0.0, 0.0, 0.0, 1.0, 0.0])


@pytest.mark.parametrize("mode", ["yesterday", "yesterday_scaled"])
def test_first_day_falls_back_to_the_clear_sky_times_the_measured_index(exo, mode):
    f, clear, pv = persistence(exo, mode), exo.pv_clearsky_model_wh, exo.pv_wh
    # nothing measured yet: the index starts at 1
    assert np.array_equal(at(f, exo, 0).pv_wh, clear[:H])
    # noon of the overcast first day: steps before tomorrow's 12:00 have no yesterday;
    # from then on, today's own morning is yesterday (and today's index is not, so the
    # scaled mode has no ratio: 1)
    k = 72
    index = index_by_hand(exo, k)
    assert 0.2 < index < 0.25
    fc = at(f, exo, k).pv_wh
    np.testing.assert_allclose(fc[:DAY - k], clear[k:DAY] * index, rtol=1e-12)
    assert np.array_equal(fc[DAY - k:], pv[:k])
    # 22:00: no sun over the last 2 h, the last index estimated (around sunset) is held
    k = 132
    assert index_by_hand(exo, k) is None
    held = held_index_by_hand(exo, k)
    assert held != index
    np.testing.assert_allclose(at(f, exo, k).pv_wh[:DAY - k], clear[k:DAY] * held,
                               rtol=1e-12)


def test_yesterday_scaled_scales_by_todays_index_over_yesterdays(exo):
    f, pv, bound = persistence(exo, "yesterday_scaled"), exo.pv_wh, exo.pv_clearsky_wh
    # day 3 noon against day 2 noon: 1.055 / 0.990
    k = 2 * DAY + 72
    ratio = index_by_hand(exo, k) / index_by_hand(exo, k - DAY)
    assert 1.05 < ratio < 1.08
    np.testing.assert_allclose(at(f, exo, k).pv_wh,
                               np.minimum(pv[k - DAY:k] * ratio, bound[k:k + H]), rtol=1e-12)
    # day 2 noon against the overcast day 1: 0.99 / 0.217 = 4.6, clipped to 3
    k = DAY + 72
    assert index_by_hand(exo, k) / index_by_hand(exo, k - DAY) > 4
    np.testing.assert_allclose(at(f, exo, k).pv_wh,
                               np.minimum(pv[k - DAY:k] * 3.0, bound[k:k + H]), rtol=1e-12)
    # 22:00 of day 2: no index today, so no ratio: yesterday as it was (under the bound)
    k = DAY + 132
    assert np.array_equal(at(f, exo, k).pv_wh, np.minimum(pv[k - DAY:k], bound[k:k + H]))


def test_last_hour_holds_the_mean_of_the_last_hours_pv(exo):
    f = persistence(exo, "last_hour")
    fc = at(f, exo, 80).pv_wh
    assert np.array_equal(fc, np.full(H, fc[0]))
    assert fc[0] == pytest.approx(sum(exo.pv_wh[74:80]) / 6, rel=1e-12)
    assert at(f, exo, 3).pv_wh[0] == pytest.approx(sum(exo.pv_wh[:3]) / 3, rel=1e-12)
    assert np.isnan(at(f, exo, 0).pv_wh).all()  # nothing measured: nothing believed


def _measured_forecasters(exo):
    return [persistence(exo, m) for m in MODES] + [ClearSkyForecaster(exo, H, STEP)]


def test_indoor_temperature_now_is_element_0_and_is_held_before_any_outdoor_reading(exo):
    t = exo.t_house_c
    for f in _measured_forecasters(exo):
        for k in (1, 50, 200, 431, len(exo.times) - 3):
            assert at(f, exo, k).t_house_c[0] == t[k], k
        assert np.array_equal(at(f, exo, 0).t_house_c, np.full(H, t[0]))


def _true_weather_is_the_forecast_weather(exo, k, dni_index):
    """``exo`` with a truth whose weather the forecast made at ``k`` predicts exactly: every
    day's ambient temperature and wind those of the first day, the DNI pvlib's clear-sky
    DNI times ``dni_index`` (per step of the horizon; 0 elsewhere); the house's states and
    temperature rerun on it from scratch (``house_states``, with its warm-up)."""
    n = len(exo.times)
    weather = exo.weather.copy()
    for name in ("temp_air", "wind_speed"):
        weather[name] = np.resize(weather[name].to_numpy()[:DAY], n)
    dni = np.zeros(n)
    dni[k:k + H] = exo.dni_clearsky_w_m2[k:k + H] * dni_index
    weather["dni"] = dni
    _, x = house_states(weather, exo.house, CFG.site.latitude_deg, CFG.site.longitude_deg)
    return replace(exo, weather=weather, t_house_c=x[:-1, 1], house_state_c=x[:-1])


def test_given_the_true_weather_the_indoor_forecast_is_the_true_temperature(exo):
    """The house stepped from its state now on a forecast weather that is the truth gives the
    true indoor temperature: for the clear-sky forecast (its index held at ``k``, 0 where the
    clear-sky PV is under 1 Wh) and for yesterday's PV (the index per step: yesterday's PV
    over today's clear sky, clipped to [0, 1.2])."""
    clear = exo.pv_clearsky_model_wh
    for k in (200, 2 * DAY + 72):  # day 2 09:20 (sunny), day 3 noon
        sunny = clear[k:k + H] >= 1.0
        held = np.where(sunny, held_index_by_hand(exo, k), 0.0)
        yesterday = np.where(sunny, np.clip(exo.pv_wh[k - DAY:k] / np.where(sunny, clear[k:k + H],
                                                                             1.0), 0.0, 1.2), 0.0)
        assert held.max() > 0.5 and yesterday.max() > 0.5
        for make, index in ((lambda e: ClearSkyForecaster(e, H, STEP), held),
                            (lambda e: persistence(e, "yesterday"), yesterday)):
            truth = _true_weather_is_the_forecast_weather(exo, k, index)
            fc = at(make(truth), truth, k).t_house_c
            np.testing.assert_allclose(fc, truth.t_house_c[k:k + H], rtol=0, atol=1e-9)
            assert np.ptp(fc) > 0.3  # the sun and the night do move it
        # and the true weather of the bundled week is not that: the forecast misses it
        assert np.abs(at(ClearSkyForecaster(exo, H, STEP), exo, k).t_house_c
                      - exo.t_house_c[k:k + H]).max() > 0.2


def test_a_house_at_rest_in_constant_weather_stays_at_rest(exo):
    """No sun, 25 degC and 2 m/s every step, the house at its steady state: the forecast is
    that state's indoor temperature all horizon, t_am + C1 Q_int / (sum of conductances to
    the outside) (worked out by hand in test_house)."""
    p, n = CFG.house, len(exo.times)
    weather = exo.weather.assign(temp_air=25.0, wind_speed=2.0, dni=0.0)
    _, x = house_states(weather, exo.house, CFG.site.latitude_deg, CFG.site.longitude_deg)
    calm = replace(exo, weather=weather, house_state_c=x[:-1], t_house_c=x[:-1, 1],
                   dni_clearsky_w_m2=np.zeros(n))
    g = 1 / p.r_window_c_per_w + 1 / p.r_wall_c_per_w + 1 / (p.r_attic_c_per_w
                                                             + p.r_roof_c_per_w)
    t_rest = 25.0 + p.c1_internal * 625.0 / g
    for f in _measured_forecasters(calm):
        for k in (0, 1, 300):
            np.testing.assert_allclose(at(f, calm, k).t_house_c, t_rest, rtol=1e-10)


@pytest.mark.parametrize("make", [
    *(lambda e, m=m: persistence(e, m) for m in MODES),
    lambda e: ClearSkyForecaster(e, H, STEP),
    lambda e: noisy(e, pv_error_pct=30.0, cloud_events_per_day=2.0),
], ids=[*MODES, "clearsky", "noisy"])
def test_schedule_bound_time_and_length(exo, make):
    f, n = make(exo), len(exo.times)
    for k in (0, 200, n - H, n - 10):
        fc = at(f, exo, k)
        length = min(H, n - k)
        assert fc.time == exo.times[k]
        assert len(fc) == len(fc.t_house_c) == len(fc.secondary_wh) == length
        assert np.array_equal(fc.secondary_wh, exo.secondary_wh[k:k + length])
        assert np.array_equal(fc.pv_clearsky_wh, exo.pv_clearsky_wh[k:k + length])
        assert (np.nan_to_num(fc.pv_wh) >= 0).all()


def _future_changed(exo, k, rng):
    """``exo`` with everything a house cannot know at the start of step ``k`` redrawn: the
    PV from ``k`` on, every weather column from ``k`` on, the house's temperature and state
    after ``k``."""
    pv, t, x = exo.pv_wh.copy(), exo.t_house_c.copy(), exo.house_state_c.copy()
    pv[k:] = rng.uniform(0, 300, len(pv) - k)
    t[k + 1:] = rng.uniform(0, 50, len(t) - k - 1)
    x[k + 1:] = rng.uniform(0, 50, x[k + 1:].shape)
    weather = exo.weather.copy()
    for name in weather.columns:
        weather.iloc[k:, weather.columns.get_loc(name)] = rng.uniform(0, 900, len(t) - k)
    return replace(exo, pv_wh=pv, t_house_c=t, house_state_c=x, weather=weather)


def test_no_look_at_the_future(exo):
    rng = np.random.default_rng(1)
    for k in (1, 80, 216, 300, 400):  # day 1 and day 2 afternoons, day 3 night, day 3 noon
        future = _future_changed(exo, k, rng)
        for f, g in zip(_measured_forecasters(exo), _measured_forecasters(future),
                        strict=True):
            a, b = at(f, exo, k), at(g, future, k)
            assert np.array_equal(a.pv_wh, b.pv_wh) and np.array_equal(a.t_house_c,
                                                                        b.t_house_c), k
    # the test has teeth: the step just measured does count (day 3 noon, where the scaled
    # mode's ratio is not clipped)
    k = 2 * DAY + 72
    pv = exo.pv_wh.copy()
    pv[k - 1] += 50.0
    for f, g in zip(_measured_forecasters(exo), _measured_forecasters(replace(exo, pv_wh=pv)),
                    strict=True):
        assert not np.array_equal(at(f, exo, k).pv_wh, at(g, exo, k).pv_wh)


@pytest.mark.parametrize("change", ["state_now", "temp_air", "wind_speed", "clear_sky"])
def test_the_indoor_forecast_reads_the_state_now_yesterdays_weather_and_the_clear_sky(
        exo, change):
    """What the indoor forecast at ``k`` may read does count: the house's state at ``k``,
    the outdoor readings of the day before, the clear-sky DNI of the horizon."""
    k = 2 * DAY + 72
    x, weather = exo.house_state_c.copy(), exo.weather.copy()
    dni = exo.dni_clearsky_w_m2.copy()
    if change == "state_now":
        x[k, 3] += 2.0  # the internal mass, which the thermometer does not read
        changed = replace(exo, house_state_c=x)
    elif change == "clear_sky":
        dni[k + 10] += 300.0
        changed = replace(exo, dni_clearsky_w_m2=dni)
    else:
        weather.iloc[k - DAY + 10, weather.columns.get_loc(change)] += 5.0
        changed = replace(exo, weather=weather)
    for f, g in zip(_measured_forecasters(exo), _measured_forecasters(changed), strict=True):
        a, b = at(f, exo, k).t_house_c, at(g, changed, k).t_house_c
        assert a[0] == b[0]  # the reading now is the reading now
        assert not np.array_equal(a, b), change


# --- clear sky -----------------------------------------------------------------------------


def test_clearsky_is_the_model_times_the_measured_index(exo):
    f, clear = ClearSkyForecaster(exo, H, STEP), exo.pv_clearsky_model_wh
    for k in (80, DAY + 72, 2 * DAY + 130):  # overcast noon, clear noon, a night (held)
        np.testing.assert_allclose(at(f, exo, k).pv_wh,
                                   clear[k:k + H] * held_index_by_hand(exo, k), rtol=1e-12)
    assert np.array_equal(at(f, exo, 0).pv_wh, clear[:H])  # no measurement yet: index 1


def test_clearsky_index_is_clipped_to_0_and_1_2(exo):
    clear = exo.pv_clearsky_model_wh
    bright = ClearSkyForecaster(replace(exo, pv_wh=2 * clear), H, STEP)
    np.testing.assert_allclose(at(bright, exo, 80).pv_wh, 1.2 * clear[80:80 + H])
    dark = ClearSkyForecaster(replace(exo, pv_wh=np.zeros_like(clear)), H, STEP)
    assert np.array_equal(at(dark, exo, 80).pv_wh, np.zeros(H))
    assert np.array_equal(at(dark, exo, 132).pv_wh, np.zeros(H))  # held through the night


# --- noisy ---------------------------------------------------------------------------------


def test_noisy_without_error_is_the_perfect_forecast_bit_for_bit(exo):
    perfect = PerfectForecaster(exo, H)
    for f in (noisy(exo), noisy(exo, seed=7, correlation_h=0.5, cloud_event_depth=1.0)):
        for k in range(0, len(exo.times), 5):
            a, b = at(f, exo, k), at(perfect, exo, k)
            for name in ("pv_wh", "t_house_c", "secondary_wh", "pv_clearsky_wh"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
            assert a.time == b.time


LEADS = (6, 36, 72, 144)  # steps: 1 h, 6 h, 12 h, 24 h


def _lead_sums(exo, **fields):
    """Per seed and lead: sum of squared errors, of the forecast and of the truth's square
    and value over the daylight targets (truth > 0) of forecasts made every 3rd step."""
    out = np.zeros((len(SEEDS), len(LEADS), 4))
    times, truth = exo.times, exo.pv_wh
    for s, seed in enumerate(SEEDS):
        f = noisy(exo, seed=seed, **fields)
        for k in range(0, exo.n_steps, 3):
            fc = f.forecast(times[k], Observation(times[k], np.nan, np.nan)).pv_wh
            for i, lead in enumerate(LEADS):
                t = truth[k + lead - 1]
                if t > 0:
                    out[s, i] += ((fc[lead - 1] - t) ** 2, fc[lead - 1], t * t, t)
    return out


@pytest.fixture(scope="module")
def errors_30pct(exo):
    return _lead_sums(exo, pv_error_pct=30.0)


def _within_3_se(per_seed, expected):
    mean, se = per_seed.mean(), per_seed.std(ddof=1) / np.sqrt(len(per_seed))
    assert abs(mean - expected) < 3 * se, (mean, expected, se)
    return mean, se


def test_noisy_rmse_at_24h_lead_is_pv_error_pct(errors_30pct):
    """Each seed's squared error over the truth's square at 24 h lead (daylight targets) has
    expectation r**2 = 0.09 exactly (the factor's variance), whatever the truth: the mean
    over 200 seeds must be within 3 standard errors (from the seeds' spread; a seed's
    targets are correlated over hours, so the seeds are the independent samples) of it. The
    tolerance is tight enough to mean something: in RMSE terms under +-2 points of 30 %."""
    mse_ratio = errors_30pct[:, -1, 0] / errors_30pct[:, -1, 2]
    mean, se = _within_3_se(mse_ratio, 0.30**2)
    assert 100 * np.sqrt(0.09 + 3 * se) - 100 * np.sqrt(0.09 - 3 * se) < 4.0
    assert 100 * np.sqrt(mean) == pytest.approx(30.0, abs=2.0)


def test_noisy_error_grows_with_lead_as_its_square_root(errors_30pct):
    mse_ratio = errors_30pct[:, :, 0] / errors_30pct[:, :, 2]
    means = [_within_3_se(mse_ratio[:, i], 0.09 * lead / 144)[0]
             for i, lead in enumerate(LEADS)]
    assert np.all(np.diff(means) > 0)


def test_noisy_bias_shifts_the_mean_ratio(exo):
    k = 216
    np.testing.assert_allclose(at(noisy(exo, bias_pct=20.0), exo, k).pv_wh,
                               1.2 * exo.pv_wh[k:k + H], rtol=1e-15)
    sums = _lead_sums(exo, pv_error_pct=30.0, bias_pct=-20.0)
    for i in range(len(LEADS)):  # sum of forecasts over sum of the truth: expectation 0.8
        _within_3_se(sums[:, i, 1] / sums[:, i, 3], 0.8)


def test_noisy_same_seed_same_forecast_another_seed_another(exo):
    a, b, c = (noisy(exo, pv_error_pct=30.0, seed=s) for s in (3, 3, 4))
    assert np.array_equal(at(a, exo, 216).pv_wh, at(b, exo, 216).pv_wh)
    assert not np.allclose(at(a, exo, 216).pv_wh, at(c, exo, 216).pv_wh)


def _s2(lead_steps):
    return np.log1p((0.3 * np.sqrt(lead_steps * STEP / 86400)) ** 2)


def test_noisy_forecasts_of_one_target_agree_and_close_in(exo):
    """The error of step 250 (day 2, 17:40) as forecast from 144 steps before to the step
    itself: one latent value, scaled down as the lead shrinks."""
    f, target = noisy(exo, pv_error_pct=30.0, seed=11), 250
    truth = exo.pv_wh[target]
    leads = np.arange(H, 0, -1)  # forecasts made at target - 143 .. target
    log_ratio = np.array([np.log(at(f, exo, target - lead + 1).pv_wh[lead - 1] / truth)
                          for lead in leads])
    s2 = _s2(leads)
    latent = (log_ratio + s2 / 2) / np.sqrt(s2)
    np.testing.assert_allclose(latent, latent[0], rtol=1e-9)
    assert np.all(np.diff(np.abs(log_ratio + s2 / 2)) < 0)


def test_noisy_latent_series_is_a_unit_variance_ar1(flat):
    """The latent value of every step, read back from the forecasts: per seed, its mean
    square (expectation 1) and its products at lags 1 and 18 (expectation rho**lag, with
    rho = exp(-600 s / 3 h))."""
    rho = np.exp(-STEP / (3 * 3600))
    stats = []
    for seed in SEEDS:
        f = noisy(flat, pv_error_pct=30.0, seed=seed)
        z = np.concatenate([
            (np.log(at(f, flat, k).pv_wh / 50.0) + _s2(np.arange(1, H + 1)) / 2)
            / np.sqrt(_s2(np.arange(1, H + 1)))
            for k in range(0, len(flat.times), H)])
        stats.append((np.mean(z * z), np.mean(z[1:] * z[:-1]), np.mean(z[18:] * z[:-18])))
    stats = np.array(stats)
    for column, expected in enumerate((1.0, rho, rho**18)):
        _within_3_se(stats[:, column], expected)


def test_cloud_events_lift_the_forecast_to_the_undipped_truth(flat):
    """Inside an event the forecast says truth / (1 - depth), at most the clear sky: 50 Wh
    under 100 Wh with depth 0.2 gives 62.5, with depth 0.7 the clear sky's 100. Events
    cover each step with probability 1 - exp(-rate x length): 3 a day of 2 h, 22 %."""
    covered = []
    for seed in SEEDS:
        fcs = {d: np.concatenate([at(noisy(flat, seed=seed, cloud_events_per_day=3.0,
                                           cloud_event_depth=d), flat, k).pv_wh
                                  for k in range(0, len(flat.times), H)])
               for d in (0.2, 0.7)}
        inside = fcs[0.2] != 50.0
        np.testing.assert_allclose(fcs[0.2][inside], 62.5, rtol=1e-15)
        assert np.all(fcs[0.7][inside] == 100.0)
        assert np.all(fcs[0.7][~inside] == 50.0)
        covered.append(inside.mean())
    _within_3_se(np.array(covered), 1 - np.exp(-3.0 / DAY * 12))


def test_cloud_events_on_the_real_sky_leave_the_error_elsewhere_alone(exo):
    truth, clear = exo.pv_wh, exo.pv_clearsky_model_wh
    calm = noisy(exo, pv_error_pct=30.0, seed=5)
    stormy = noisy(exo, pv_error_pct=30.0, seed=5, cloud_events_per_day=4.0)
    events = noisy(exo, seed=5, cloud_events_per_day=4.0)  # the events alone
    lifted = 0
    for k in range(0, exo.n_steps, H):
        e = at(events, exo, k).pv_wh
        window = slice(k, k + H)
        assert np.all(e >= truth[window]) and np.all(e <= np.maximum(truth[window],
                                                                     clear[window]))
        same = e == truth[window]
        lifted += int((~same).sum())
        a, b = at(calm, exo, k).pv_wh, at(stormy, exo, k).pv_wh
        assert np.array_equal(a[same], b[same])
        np.testing.assert_allclose(b[~same], a[~same] * e[~same] / truth[window][~same])
    assert lifted > 0


# --- factory -------------------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "cls"), [
    (ForecastKind.PERFECT, PerfectForecaster), (ForecastKind.PERSISTENCE, PersistenceForecaster),
    (ForecastKind.CLEARSKY, ClearSkyForecaster), (ForecastKind.NOISY, NoisyForecaster),
])
def test_make_forecaster_dispatches_on_kind(exo, kind, cls):
    cfg = CFG.updated(controller={"horizon_steps": 72},
                      forecast={"kind": kind, "persistence": "last_hour", "pv_error_pct": 30.0,
                                "seed": 9, "clearsky_index_h": 1.0})
    f = make_forecaster(cfg, exo)
    assert type(f) is cls
    fc = at(f, exo, 216)
    assert len(fc) == 72
    if cls is PerfectForecaster:
        assert np.array_equal(fc.pv_wh, exo.pv_wh[216:288])
    else:
        assert f.cfg == cfg.forecast and f.step_s == STEP
        direct = cls(exo, 72, STEP, cfg.forecast)
        assert np.array_equal(fc.pv_wh, at(direct, exo, 216).pv_wh)
