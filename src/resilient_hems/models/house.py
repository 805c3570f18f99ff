"""Linear four-state RC house model of Cui et al. 2019 (AC off), used for the fridge's T_house.

States are wall, indoor air, attic and internal-mass temperatures; inputs are ambient and
sol-air temperatures and internal, solar and AC heat gains. The model is discretised exactly
(zero-order hold, matrix exponential). Units: W, J, degC, s, m2.

The sun's geometry of a run is computed once (:func:`house_geometry`) and the inputs of any
run of steps made from it and their weather (:func:`inputs_from_weather`). The model runs
as a batch from a warmed-up start (:func:`house_states`, :func:`indoor_temperature`: the
house's true temperature) or step by step from any state (:class:`HouseModel`,
:func:`indoor_from_state`, :class:`IndoorResponse`: the forecasts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import pvlib
from scipy.linalg import expm

from resilient_hems.config import HouseConfig

STATE_NAMES: tuple[str, ...] = ("t_wall_c", "t_in_c", "t_attic_c", "t_im_c")
INPUT_NAMES: tuple[str, ...] = ("t_am_c", "t_sol_w_c", "t_sol_r_c", "q_int_w", "q_sol_w", "q_ac_w")
_T_IN = STATE_NAMES.index("t_in_c")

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


@dataclass(frozen=True)
class HouseGeometry:
    """The sun's geometry of the house per step, computed once for a run: everything of the
    solar inputs that does not depend on the weather (evaluated at the middle of each step;
    zero while the sun is below the horizon).

    Attributes
    ----------
    f_w : np.ndarray
        Facade factor F_w [-], shape (n,): the mean over the four walls of the cosine of the
        sun's angle of incidence (clipped at 0), so that F_w * DNI is the beam irradiance on
        the walls' average square metre [W/m2 per W/m2 of DNI].
    f_r : np.ndarray
        Roof factor F_r [-], shape (n,): the cosine of the apparent zenith (flat roof).
    aperture : np.ndarray
        Window aperture [-], shape (n,): the sum over the four windows of the same cosines
        (the solar gain is DNI * SHGC * window area * aperture [W]).
    """

    f_w: np.ndarray
    f_r: np.ndarray
    aperture: np.ndarray

    def __len__(self) -> int:
        return len(self.f_w)

    def __getitem__(self, steps: slice) -> HouseGeometry:
        """The geometry of a slice of the steps."""
        return HouseGeometry(self.f_w[steps], self.f_r[steps], self.aperture[steps])


def house_geometry(
    times: pd.DatetimeIndex, latitude_deg: float, longitude_deg: float, step_s: float
) -> HouseGeometry:
    """The house's sun geometry of the steps starting at ``times`` (tz-aware), at a site
    [deg N, deg E], steps of ``step_s`` [s]: the sun is evaluated at the middle of each step
    (one pvlib solar-position call for all the steps)."""
    # Weather rows label the start of an interval: evaluate the sun at its middle.
    sun = pvlib.solarposition.get_solarposition(
        times + pd.Timedelta(seconds=step_s / 2), latitude_deg, longitude_deg
    )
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
    return HouseGeometry(
        f_w=cos_facade.mean(axis=1),  # four equal walls: area-weighted mean = plain mean
        f_r=np.where(up, np.clip(np.cos(np.radians(zen)), 0.0, None), 0.0),
        aperture=cos_facade.sum(axis=1),
    )


def inputs_from_weather(
    geometry: HouseGeometry,
    p: HouseConfig,
    dni: np.ndarray,
    temp_air: np.ndarray,
    wind_speed: np.ndarray,
) -> np.ndarray:
    """Input sequence of the house model for any run of steps, from their geometry and
    weather (cheap: no solar position).

    Parameters
    ----------
    geometry : HouseGeometry
        The steps' sun geometry (a slice of the run's), length n.
    p : HouseConfig
        House parameters (areas [m2], SHGC, absorptance, gains [W]).
    dni : np.ndarray
        Direct normal irradiance [W/m2], shape (n,); negative values count as 0.
    temp_air : np.ndarray
        Ambient temperature [degC], shape (n,).
    wind_speed : np.ndarray
        Wind speed [m/s], shape (n,).

    Returns
    -------
    np.ndarray
        Shape (n, 6), columns as ``INPUT_NAMES``: T_am, T_sol_w, T_sol_r [degC],
        Q_int, Q_sol, Q_ac [W].
    """
    dni = np.clip(np.asarray(dni, dtype=float), 0.0, None)
    t_am = np.asarray(temp_air, dtype=float)
    h_c = 11.4 + 5.7 * np.asarray(wind_speed, dtype=float)  # [W/(m2 K)]
    u = np.zeros((len(geometry), 6))
    u[:, 0] = t_am
    u[:, 1] = t_am + p.absorptance * geometry.f_w * dni / h_c
    u[:, 2] = t_am + p.absorptance * geometry.f_r * dni / h_c
    u[:, 3] = p.n_people * p.gain_per_person_w + p.appliance_gain_w
    u[:, 4] = dni * p.shgc * p.window_area_m2 * geometry.aperture
    if not np.isfinite(u).all():
        raise ValueError("weather contains non-finite values")
    return u


def house_inputs(
    weather: pd.DataFrame,
    p: HouseConfig,
    latitude_deg: float,
    longitude_deg: float,
    step_s: float,
    geometry: HouseGeometry | None = None,
) -> np.ndarray:
    """Input sequence of the house model from weather: :func:`inputs_from_weather` on
    :func:`house_geometry` of the weather's steps.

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
    geometry : HouseGeometry, optional
        The weather steps' geometry if already computed (same site and step).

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
    if geometry is None:
        geometry = house_geometry(weather.index, latitude_deg, longitude_deg, step_s)
    elif len(geometry) != len(weather):
        raise ValueError(f"geometry has {len(geometry)} steps, weather {len(weather)}")
    return inputs_from_weather(
        geometry,
        p,
        weather["dni"].to_numpy(dtype=float),
        weather["temp_air"].to_numpy(dtype=float),
        weather["wind_speed"].to_numpy(dtype=float),
    )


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


@dataclass(frozen=True)
class HouseModel:
    """The house's discrete model at one step: ``x[k+1] = ad x[k] + bd u[k]``, with the
    parameters that make its inputs (:meth:`inputs`).

    Attributes
    ----------
    p : HouseConfig
        House parameters.
    step_s : float
        Step [s].
    a, b : np.ndarray
        Continuous matrices (``continuous_matrices``), shapes (4, 4) and (4, 6).
    ad, bd : np.ndarray
        Their exact zero-order-hold discretisation at ``step_s`` (``discretise``).
    """

    p: HouseConfig
    step_s: float
    a: np.ndarray
    b: np.ndarray
    ad: np.ndarray
    bd: np.ndarray

    @classmethod
    def of(cls, p: HouseConfig, step_s: float) -> HouseModel:
        """The model of house ``p`` at steps of ``step_s`` [s] (> 0)."""
        if step_s <= 0:
            raise ValueError(f"step_s ({step_s}) must be positive")
        a, b = continuous_matrices(p)
        ad, bd = discretise(a, b, step_s)
        return cls(p, step_s, a, b, ad, bd)

    def inputs(self, geometry: HouseGeometry, dni: np.ndarray, temp_air: np.ndarray,
               wind_speed: np.ndarray) -> np.ndarray:
        """:func:`inputs_from_weather` with this house's parameters, shape (n, 6)."""
        return inputs_from_weather(geometry, self.p, dni, temp_air, wind_speed)


def warmed_up_states(model: HouseModel, inputs: np.ndarray) -> np.ndarray:
    """States of the house over ``inputs`` (shape (n, 6), n >= 1) from a warmed-up start
    [degC], shape (n + 1, 4): row k is the state at the start of step k, row n at the end.

    The initial state is made irrelevant by a warm-up: start from the steady state of the
    mean inputs of the first 24 h (or of all the inputs if shorter), then run
    ``p.warmup_days`` days repeating the first day's inputs cyclically, then the real inputs.
    The slowest mode of the default house (mostly the internal mass) has a time constant of
    about 68 h (2.8 d), so 7 days of warm-up leave about exp(-7 d / tau) ~ 8 % of the initial
    error, and repeating the first day makes the state consistent with the periodic response
    to the start's weather.
    """
    u = np.asarray(inputs, dtype=float)
    if len(u) == 0:
        raise ValueError("no steps to warm the house up on")
    steps_per_day = max(1, round(86400 / model.step_s))
    first_day = u[:steps_per_day]
    x0 = steady_state(model.a, model.b, first_day.mean(axis=0))
    n_warm = model.p.warmup_days * steps_per_day  # np.resize repeats the first day cyclically
    if n_warm:
        x0 = simulate(model.ad, model.bd, x0, np.resize(first_day, (n_warm, u.shape[1])))[-1]
    return simulate(model.ad, model.bd, x0, u)


def house_states(
    weather: pd.DataFrame,
    model: HouseModel,
    latitude_deg: float,
    longitude_deg: float,
    geometry: HouseGeometry | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The house's inputs and warmed-up state trajectory over ``weather``, AC off.

    Parameters
    ----------
    weather : pd.DataFrame
        As for :func:`house_inputs`, at least one row, steps of ``model.step_s``.
    model : HouseModel
        The house and its discrete model.
    latitude_deg, longitude_deg : float
        Site [deg N, deg E].
    geometry : HouseGeometry, optional
        The weather steps' geometry if already computed (same site and step).

    Returns
    -------
    inputs : np.ndarray
        Shape (n, 6), as :func:`house_inputs`.
    states : np.ndarray
        Shape (n + 1, 4) [degC], columns as ``STATE_NAMES``: row k is the state at the start
        of step k (:func:`warmed_up_states`).
    """
    u = house_inputs(weather, model.p, latitude_deg, longitude_deg, model.step_s, geometry)
    return u, warmed_up_states(model, u)


def indoor_temperature(
    weather: pd.DataFrame,
    p: HouseConfig,
    latitude_deg: float,
    longitude_deg: float,
    step_s: float,
) -> np.ndarray:
    """Indoor air temperature T_in at the start of each weather step [degC], AC off: the
    indoor air column of :func:`house_states`'s states, from a warmed-up start
    (:func:`warmed_up_states`).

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
    model = HouseModel.of(p, step_s)
    u = house_inputs(weather, p, latitude_deg, longitude_deg, step_s)
    if len(u) == 0:
        return np.empty(0)
    return warmed_up_states(model, u)[:-1, _T_IN]


def indoor_from_state(model: HouseModel, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Indoor air temperature of the house stepped from state ``x0`` (shape (4,) [degC]) on
    ``inputs`` (shape (n, 6)), step by step (:func:`simulate`) [degC], length n: element 0
    is ``x0``'s indoor air temperature, element i holds during step i (as
    :func:`indoor_temperature`). The plain recursion, the reference of
    :class:`IndoorResponse`."""
    return simulate(model.ad, model.bd, x0, inputs)[:-1, _T_IN]


RESPONSE_BLOCK_STEPS = 72
"""Steps of :class:`IndoorResponse`'s block: its matrices grow as the square of the block
(250 kB at 72) and a run of steps costs two matrix products per block. 72 was the fastest
of 24, 48, 72 and 144 for runs of 144 and 2000 steps, some 25x faster than the recursion."""


@dataclass(frozen=True)
class IndoorResponse:
    """:func:`indoor_from_state` as precomputed linear maps, for the many short runs of a
    forecaster (a few matrix products a call instead of a loop over the steps; equal to
    rounding, about 1e-13 degC). Within a block of ``b`` steps from state ``x``,

    ``t_in[i] = free[i] @ x + sum_{j < i} forced[i, j] @ u[j]``, with ``free[i]`` the indoor
    row of ``ad**i`` and ``forced[i, j]`` that of ``ad**(i - 1 - j) @ bd``;

    the next block starts from ``carry @ x + sum_j carry_forced[:, j] @ u[j]``
    (``ad**b`` and ``ad**(b - 1 - j) @ bd``), so a run of any length is a chain of blocks.

    Attributes
    ----------
    free : np.ndarray
        Shape (b, 4) [-].
    forced : np.ndarray
        Shape (b, b, 6) [degC per unit of each input]; zero for j >= i.
    carry : np.ndarray
        Shape (4, 4) [-].
    carry_forced : np.ndarray
        Shape (4, b, 6) [degC per unit of each input].
    """

    free: np.ndarray
    forced: np.ndarray
    carry: np.ndarray
    carry_forced: np.ndarray

    @classmethod
    def of(cls, model: HouseModel, block: int = RESPONSE_BLOCK_STEPS) -> IndoorResponse:
        """The response of ``model`` in blocks of ``block`` steps (>= 1)."""
        if block < 1:
            raise ValueError(f"block ({block}) must be at least 1")
        powers = np.empty((block + 1, *model.ad.shape))
        powers[0] = np.eye(len(model.ad))
        for i in range(1, block + 1):
            powers[i] = model.ad @ powers[i - 1]
        markov = powers[:block] @ model.bd  # (b, 4, 6): ad**m bd
        lag = np.arange(block)[:, None] - 1 - np.arange(block)[None, :]  # i - 1 - j
        forced = np.where((lag >= 0)[..., None], markov[np.maximum(lag, 0), _T_IN], 0.0)
        return cls(free=powers[:block, _T_IN].copy(), forced=forced, carry=powers[block],
                   carry_forced=np.ascontiguousarray(markov[::-1].transpose(1, 0, 2)))

    def __call__(self, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """T_in of the ``len(inputs)`` steps from state ``x0`` [degC]: element 0 is ``x0``'s
        indoor air temperature, element i holds during step i."""
        u = np.asarray(inputs, dtype=float)
        x, n, block = np.asarray(x0, dtype=float), len(u), len(self.free)
        out = np.empty(n)
        for start in range(0, n, block):
            b = min(block, n - start)
            flat = u[start:start + b].ravel()
            forced = self.forced if b == block else self.forced[:b, :b]
            out[start:start + b] = self.free[:b] @ x + forced.reshape(b, flat.size) @ flat
            if start + b < n:  # a full block: carry its end state into the next
                x = self.carry @ x + self.carry_forced.reshape(len(x), flat.size) @ flat
        return out
