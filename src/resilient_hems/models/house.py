"""Linear four-state RC house model of Cui et al. 2019 (AC off), used for the fridge's T_house.

States are wall, indoor air, attic and internal-mass temperatures; inputs are ambient and
sol-air temperatures and internal, solar and AC heat gains. The model is discretised exactly
(zero-order hold, matrix exponential). Units: W, J, degC, s, m2.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib
from scipy.linalg import expm

from resilient_hems.config import HouseConfig

STATE_NAMES: tuple[str, ...] = ("t_wall_c", "t_in_c", "t_attic_c", "t_im_c")
INPUT_NAMES: tuple[str, ...] = ("t_am_c", "t_sol_w_c", "t_sol_r_c", "q_int_w", "q_sol_w", "q_ac_w")

# Vertical windows and walls facing S, E, W, N (pvlib azimuth convention, degrees from north).
_FACADE_AZIMUTHS_DEG: tuple[float, ...] = (180.0, 90.0, 270.0, 0.0)


def continuous_matrices(p: HouseConfig) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time matrices of dx/dt = A x + B u.

    Parameters
    ----------
    p : HouseConfig
        Resistances [degC/W], capacitances [J/degC], gain factors [-], infiltration [W/degC].

    Returns
    -------
    a : np.ndarray
        State matrix, shape (4, 4) [1/s], states in the order of ``STATE_NAMES``.
    b : np.ndarray
        Input matrix, shape (4, 6) [1/s per degC or degC/J], inputs in the order of
        ``INPUT_NAMES``: [T_am, T_sol_w, T_sol_r, Q_int, Q_sol, Q_ac].
    """
    g_w = 2.0 / p.r_wall_c_per_w  # each half of the wall [W/degC]
    g_at = 1.0 / p.r_attic_c_per_w
    g_rf = 1.0 / p.r_roof_c_per_w
    g_im = 1.0 / p.r_internal_mass_c_per_w
    g_win = 1.0 / p.r_window_c_per_w
    g_inf = p.infiltration_w_per_c
    # Conductance form: rows are heat balances [W], divided by the capacitances below.
    a = np.array(
        [
            [-2.0 * g_w, g_w, 0.0, 0.0],
            [g_w, -(g_w + g_at + g_im + g_win + g_inf), g_at, g_im],
            [0.0, g_at, -(g_at + g_rf), 0.0],
            [0.0, g_im, 0.0, -g_im],
        ]
    )
    b = np.zeros((4, 6))
    b[0, 1] = g_w
    b[1, 0] = g_win + g_inf
    b[1, 3] = p.c1_internal
    b[1, 5] = p.c2_ac
    b[2, 2] = g_rf
    b[3, 4] = p.c3_solar
    cap = np.array(
        [p.c_wall_j_per_c, p.c_air_j_per_c, p.c_attic_j_per_c, p.c_internal_mass_j_per_c]
    )
    return a / cap[:, None], b / cap[:, None]


def discretise(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation x[k+1] = Ad x[k] + Bd u[k].

    Parameters
    ----------
    a, b : np.ndarray
        Continuous matrices, shapes (n, n) and (n, m).
    dt_s : float
        Step [s].

    Returns
    -------
    ad, bd : np.ndarray
        ``expm(A dt)`` and ``int_0^dt expm(A s) ds B``, from the exponential of the augmented
        matrix [[A, B], [0, 0]] dt.
    """
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    e = expm(aug * dt_s)
    return e[:n, :n], e[:n, n:]


def steady_state(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Equilibrium state for constant inputs: the solution of A x = -B u [degC]."""
    return np.linalg.solve(a, -b @ np.asarray(u, dtype=float))


def house_inputs(
    weather: pd.DataFrame,
    p: HouseConfig,
    latitude_deg: float,
    longitude_deg: float,
    step_s: float,
) -> np.ndarray:
    """Input sequence of the house model from weather.

    Parameters
    ----------
    weather : pd.DataFrame
        Tz-aware DatetimeIndex labelling the start of each step; columns ``dni`` [W/m2],
        ``temp_air`` [degC], ``wind_speed`` [m/s].
    p : HouseConfig
        House parameters (areas [m2], SHGC, absorptance, gains [W]).
    latitude_deg, longitude_deg : float
        Site [deg N, deg E].
    step_s : float
        Step [s]; the sun is evaluated at the middle of each step.

    Returns
    -------
    np.ndarray
        Shape (n, 6), columns as ``INPUT_NAMES``: T_am, T_sol_w, T_sol_r [degC],
        Q_int, Q_sol, Q_ac [W].
    """
    missing = {"dni", "temp_air", "wind_speed"} - set(weather.columns)
    if missing:
        raise ValueError(f"weather lacks columns {sorted(missing)}")
    if not isinstance(weather.index, pd.DatetimeIndex) or weather.index.tz is None:
        raise ValueError("weather needs a tz-aware DatetimeIndex")
    # Weather rows label the start of an interval: evaluate the sun at its middle.
    times = weather.index + pd.Timedelta(seconds=step_s / 2)
    sun = pvlib.solarposition.get_solarposition(times, latitude_deg, longitude_deg)
    zen = sun["apparent_zenith"].to_numpy()
    up = zen < 90.0
    cos_facade = np.stack(
        [
            np.cos(np.radians(pvlib.irradiance.aoi(90.0, az, zen, sun["azimuth"].to_numpy())))
            for az in _FACADE_AZIMUTHS_DEG
        ],
        axis=1,
    )
    cos_facade = np.where(up[:, None], np.clip(cos_facade, 0.0, None), 0.0)
    dni = np.clip(weather["dni"].to_numpy(dtype=float), 0.0, None)
    t_am = weather["temp_air"].to_numpy(dtype=float)
    h_c = 11.4 + 5.7 * weather["wind_speed"].to_numpy(dtype=float)  # [W/(m2 K)]
    f_w = cos_facade.mean(axis=1)  # four equal walls: area-weighted mean = plain mean
    f_r = np.where(up, np.clip(np.cos(np.radians(zen)), 0.0, None), 0.0)
    u = np.zeros((len(weather), 6))
    u[:, 0] = t_am
    u[:, 1] = t_am + p.absorptance * f_w * dni / h_c
    u[:, 2] = t_am + p.absorptance * f_r * dni / h_c
    u[:, 3] = p.n_people * p.gain_per_person_w + p.appliance_gain_w
    u[:, 4] = dni * p.shgc * p.window_area_m2 * cos_facade.sum(axis=1)
    if not np.isfinite(u).all():
        raise ValueError("weather contains non-finite values")
    return u


def simulate(ad: np.ndarray, bd: np.ndarray, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Run x[k+1] = Ad x[k] + Bd u[k].

    Parameters
    ----------
    ad, bd : np.ndarray
        Discrete matrices, shapes (4, 4) and (4, 6).
    x0 : np.ndarray
        Initial state [degC], shape (4,).
    inputs : np.ndarray
        Inputs per step, shape (n, 6).

    Returns
    -------
    np.ndarray
        States at the step boundaries [degC], shape (n + 1, 4); row 0 is ``x0``.
    """
    inputs = np.asarray(inputs, dtype=float)
    x = np.empty((len(inputs) + 1, ad.shape[0]))
    x[0] = x0
    forced = inputs @ bd.T
    for k in range(len(inputs)):
        x[k + 1] = ad @ x[k] + forced[k]
    return x


def indoor_temperature(
    weather: pd.DataFrame,
    p: HouseConfig,
    latitude_deg: float,
    longitude_deg: float,
    step_s: float,
) -> np.ndarray:
    """Indoor air temperature T_in at the start of each weather step [degC], AC off.

    The initial state is made irrelevant by a warm-up: start from the steady state of the
    mean inputs of the first 24 h (or of all the weather if shorter), then run
    ``p.warmup_days`` days repeating the first day's inputs cyclically, then the real weather.
    The slowest mode of the default house (mostly the internal mass) has a time constant of
    about 68 h (2.8 d), so 7 days of warm-up leave about exp(-7 d / tau) ~ 8 % of the initial
    error, and repeating the first day makes the state consistent with the periodic response
    to the start's weather.

    Parameters
    ----------
    weather : pd.DataFrame
        As for :func:`house_inputs`.
    p : HouseConfig
        House parameters.
    latitude_deg, longitude_deg : float
        Site [deg N, deg E].
    step_s : float
        Step of the weather rows [s].

    Returns
    -------
    np.ndarray
        T_in [degC], length ``len(weather)``; element k holds during step k.
    """
    if step_s <= 0:
        raise ValueError(f"step_s ({step_s}) must be positive")
    u = house_inputs(weather, p, latitude_deg, longitude_deg, step_s)
    if len(u) == 0:
        return np.empty(0)
    a, b = continuous_matrices(p)
    ad, bd = discretise(a, b, step_s)
    steps_per_day = max(1, round(86400 / step_s))
    first_day = u[:steps_per_day]
    x0 = steady_state(a, b, first_day.mean(axis=0))
    n_warm = p.warmup_days * steps_per_day  # np.resize repeats the first day cyclically
    if n_warm:
        x0 = simulate(ad, bd, x0, np.resize(first_day, (n_warm, u.shape[1])))[-1]
    return simulate(ad, bd, x0, u)[:-1, 1]
