"""Weather input: read (``reading``), validate (``validation``) and put on the simulation's
time grid (``timegrid``: resampling, the period's rows, padding past the data's end).

Reads the project's headed CSV (``time`` column, ISO 8601 with UTC offset, optionally gzip)
and NSRDB PSM v3 CSV downloads (via pvlib), and refuses data that would silently corrupt a
run; given the site, also irradiance that contradicts the sun (``sun``: shifted timestamps).
"""

from resilient_hems.weather.common import REQUIRED_COLUMNS, WeatherError
from resilient_hems.weather.reading import BUNDLED_IRMA, BUNDLED_YEAR, bundled_path, read_weather
from resilient_hems.weather.sun import (
    SUN_NIGHT_ELEVATION_DEG,
    SUN_NIGHT_IRRADIANCE_W_M2,
    SUN_SHIFT_SEARCH_H,
    check_sun,
)
from resilient_hems.weather.timegrid import (
    WeatherPadding,
    WeatherResampled,
    infer_step_s,
    resample_weather,
    select_period,
)
from resilient_hems.weather.validation import (
    IRRADIANCE_CLIP_W_M2,
    IRRADIANCE_MAX_W_M2,
    TEMP_AIR_RANGE_C,
    WIND_SPEED_MAX_M_S,
)

__all__ = [
    "BUNDLED_IRMA",
    "BUNDLED_YEAR",
    "IRRADIANCE_CLIP_W_M2",
    "IRRADIANCE_MAX_W_M2",
    "REQUIRED_COLUMNS",
    "SUN_NIGHT_ELEVATION_DEG",
    "SUN_NIGHT_IRRADIANCE_W_M2",
    "SUN_SHIFT_SEARCH_H",
    "TEMP_AIR_RANGE_C",
    "WIND_SPEED_MAX_M_S",
    "WeatherError",
    "WeatherPadding",
    "WeatherResampled",
    "bundled_path",
    "check_sun",
    "infer_step_s",
    "read_weather",
    "resample_weather",
    "select_period",
]
