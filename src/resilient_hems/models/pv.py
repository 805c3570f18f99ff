"""PV energy potential per step, paper eq. (1), with the Faiman module temperature (eq. 2).

The paper prints the Faiman formula as ``G/(U0 + U1 + Ws)``; the published model (Faiman
2008, and :func:`pvlib.temperature.faiman`) is ``G/(U0 + U1*Ws)``, which is used here.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib

from resilient_hems.config import PVConfig, SiteConfig


def module_temperature_c(
    irradiance_w_m2: np.ndarray, temp_air_c: np.ndarray, wind_speed_m_s: np.ndarray, p: PVConfig
) -> np.ndarray:
    """Faiman module temperature ``T_m = T_am + G/(U0 + U1*Ws)`` [degC]."""
    return np.asarray(
        pvlib.temperature.faiman(
            irradiance_w_m2, temp_air_c, wind_speed_m_s, u0=p.u0_w_m2k, u1=p.u1_w_m3sk
        ),
        dtype=float,
    )


def pv_energy_wh(
    irradiance_w_m2: np.ndarray,
    temp_air_c: np.ndarray,
    wind_speed_m_s: np.ndarray,
    p: PVConfig,
    step_s: float,
) -> np.ndarray:
    r"""PV energy potential of the array over each step [Wh], paper eq. (1).

    .. math:: E_{pv} = N P^{rated} \frac{G}{G_{std}}
              \left(1 + \frac{\gamma}{100}(T_m - T_{std})\right) \Delta t

    Negative values (only possible at absurd module temperatures) are clipped to zero.
    """
    g = np.clip(np.asarray(irradiance_w_m2, dtype=float), 0.0, None)
    t_m = module_temperature_c(g, temp_air_c, wind_speed_m_s, p)
    derate = 1.0 + p.gamma_pct_per_c / 100.0 * (t_m - p.t_std_c)
    power_w = p.n_panels * p.rated_power_w * g / p.g_std_w_m2 * derate
    return np.clip(power_w, 0.0, None) * step_s / 3600.0


def array_irradiance_w_m2(weather: pd.DataFrame, p: PVConfig, site: SiteConfig) -> np.ndarray:
    """Irradiance on the array [W/m2]: GHI for a horizontal array (the paper), else POA.

    The tilted option uses pvlib's isotropic sky with the sun at mid-step; DHI is taken
    from the file when present, else closed from GHI and DNI.
    """
    if p.plane == "horizontal":
        return weather["ghi"].to_numpy(dtype=float)
    step = weather.index[1] - weather.index[0] if len(weather) > 1 else pd.Timedelta(0)
    sun = pvlib.solarposition.get_solarposition(
        weather.index + step / 2, site.latitude_deg, site.longitude_deg, site.altitude_m
    )
    zenith = sun["apparent_zenith"].to_numpy()
    ghi = weather["ghi"].to_numpy(dtype=float)
    dni = weather["dni"].to_numpy(dtype=float)
    if "dhi" in weather:
        dhi = weather["dhi"].to_numpy(dtype=float)
    else:
        dhi = np.clip(ghi - dni * np.clip(np.cos(np.radians(zenith)), 0, None), 0, None)
    poa = pvlib.irradiance.get_total_irradiance(
        p.tilt_deg, p.azimuth_deg, zenith, sun["azimuth"].to_numpy(), dni, ghi, dhi
    )["poa_global"]
    return np.nan_to_num(np.asarray(poa, dtype=float), nan=0.0)
