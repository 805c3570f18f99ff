"""Food safety of the refrigerator through an outage: time warm, time without power and
the verdicts of two published rules, each erring towards "unsafe".

A run is described per step ``k`` (step start ``times[k]``, end ``times[k] + step_s``) by

* ``t_fr_c[k]``: fridge temperature at the start of the step [°C];
* ``t_fr_next_c[k]``: fridge temperature at the end of the step [°C] (= ``t_fr_c[k + 1]``);
* ``needed[k]``: the fridge needed power during the step;
* ``powered[k]``: the compressor got power during the step;
* ``available[k]``: the fridge could have had power during the step (the bus was up and
  the energy there would have run the compressor; :mod:`resilient_hems.sim.plant`).

Conventions
-----------
Samples and durations
    Every temperature sample stands for the step that it ends, as in
    :mod:`resilient_hems.metrics`: ``t_fr_next_c[k]`` for step ``k``, and the first
    reading ``t_fr_c[0]`` for the step before the run (the only sample that ends no step of
    the run). A run of ``n`` steps therefore has ``n + 1`` samples, ``t_fr_c[0]`` then
    ``t_fr_next_c``, each worth ``step_s`` seconds when it is warm. A step without power
    (below) is worth ``step_s`` seconds too.
Time accumulates over the run
    Both rules add up the time over the whole run: a cool sample or a powered step between
    two warm or unpowered spells pauses the count, it does not reset it (the food does not
    become safe again by cooling for 10 min). The longest single spell is reported as a
    second figure (``longest_h``).
Duration comparisons
    Durations are compared with the rule limits in integer microseconds
    (``round(seconds * 1e6)``), never in floating-point hours, so 12 samples of 600 s are
    exactly 2 h and "more than 2 h" is not triggered by rounding noise.
Failure time
    A rule fails at the **end of the step at which the time counted so far first met the
    failing condition**: the ``m``-th warm sample (or unpowered step) of the run, ``m``
    the smallest count that fails. USDA (``total > 2 h``, 10-min steps): ``m = 13``; CDC
    (``total >= 4 h``): ``m = 24``. When the sample before the run alone fails (a limit
    shorter than one step) the failure is at the run's start, ``fail_step = -1``.
Spell open at the start of the run
    A fridge above the threshold at the start (``t_fr_c[0]`` warm) was warm before the run
    for an unknown time: it counts one step (the step before the run, which that sample
    ends), whether or not the fridge cools within step 0, and ``open_at_start`` is set.
    So a fridge warm at the start with 2 h above the threshold inside the run has been
    above it for more than 2 h and fails. For the time without power there is no pre-run
    sample: ``open_at_start`` only says the first step is unpowered (in this package the
    run starts at the outage, while the fridge still had grid power).
Spell open at the end of the run
    Time in a spell still in progress at the last step is counted to the end of the run,
    and ``open_at_end`` is set: a "safe" verdict is then provisional.
Empty run
    No steps: nothing warm or unpowered (the pre-run sample ``t_fr_c[0]`` does not exist),
    0 h, both rules safe, no failure time, all flags ``False``.
Unknown temperatures
    NaN means unknown and counts as **warm**, above any threshold, unless an estimate of
    that sample is given (``t_fr_est_c``, ``t_fr_next_est_c``, e.g. a supervisor's model
    estimate; NaN there: no estimate), in which case the estimate is used. The metrics say
    how many samples were unknown and how many of those an estimate filled, so a verdict
    that rests on anything but readings says so.
Without power (CDC)
    A step counts as without power when the fridge could not have run for lack of energy
    (``~available``: the AC bus down in a brown-out, or the fridge shed in a shortfall, or
    PV plus the battery not enough for the compressor), whether or not it needed to run,
    **or** when it needed power and did not get it (``needed & ~powered``). A step in which
    a controller kept a fridge that did not need power idle while the energy was there
    does not count: the food was held cold on a circuit that had power. ``needed``,
    ``powered`` and ``available`` are booleans (cast with ``numpy.asarray(..., dtype=bool)``);
    they have no "unknown" value.

Rule sources
------------
* USDA, FoodSafety.gov, "Food Safety During Power Outage": discard refrigerated
  perishable food that has been above 40 °F (4.444 °C, :data:`USDA_TEMP_C`) for more than
  2 hours. The page speaks of the time above 40 °F, not of one spell, so the time adds up.
* CDC, "Keep Food Safe After a Disaster or Emergency" (the rule cited by the paper):
  a refrigerator keeps food safe for up to 4 hours without power; perishable food should
  be thrown out after 4 hours or more without power. Read consistently with the USDA
  rule: the hours without power add up over the run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

__all__ = [
    "CDC_MAX_NO_POWER_H",
    "DEFAULT_RULES",
    "USDA_MAX_H",
    "USDA_TEMP_C",
    "USDA_TEMP_F",
    "FoodSafetyRules",
    "RuleVerdict",
    "TemperatureSamples",
    "cdc_verdict",
    "find_spells",
    "food_safety_metrics",
    "longest_above_band_h",
    "longest_not_served_h",
    "longest_spell",
    "temperature_samples",
    "usda_verdict",
    "without_power",
]

MetricValue = float | int | bool | str | None

USDA_TEMP_F: Final = 40.0
"""USDA / FoodSafety.gov threshold [°F]."""
USDA_TEMP_C: Final = (USDA_TEMP_F - 32.0) * 5.0 / 9.0
"""The same in °C, computed: 4.444... (not 4.4)."""
USDA_MAX_H: Final = 2.0
"""USDA: more than this above :data:`USDA_TEMP_C` fails [h]."""
CDC_MAX_NO_POWER_H: Final = 4.0
"""CDC: this or more without power fails [h]."""


@dataclass(frozen=True)
class FoodSafetyRules:
    """Thresholds of the food-safety rules; the one source of their defaults
    (``config.FoodSafetyConfig`` takes its defaults from :data:`DEFAULT_RULES`).

    Parameters
    ----------
    usda_temp_c : float, default :data:`USDA_TEMP_C`
        Temperature above which food is at risk [°C]. 40 °F (4.444 °C), USDA /
        FoodSafety.gov, "Food Safety During Power Outage".
    usda_max_h : float, default 2.0
        Time above ``usda_temp_c`` of *more than* this fails [h]. 2 h, same source.
    cdc_max_no_power_h : float, default 4.0
        Time without power of this *or more* fails [h]. 4 h, CDC, "Keep Food Safe After a
        Disaster or Emergency" (the rule used in the paper).
    """

    usda_temp_c: float = USDA_TEMP_C
    usda_max_h: float = USDA_MAX_H
    cdc_max_no_power_h: float = CDC_MAX_NO_POWER_H

    def __post_init__(self) -> None:
        if not np.isfinite(self.usda_temp_c):
            raise ValueError(f"usda_temp_c must be finite, got {self.usda_temp_c}")
        for name in ("usda_max_h", "cdc_max_no_power_h"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")


DEFAULT_RULES: Final = FoodSafetyRules()


@dataclass(frozen=True)
class RuleVerdict:
    """Outcome of one rule on one run.

    Attributes
    ----------
    safe : bool
        The time the rule counts never met its failing condition within the run.
    fail_step : int or None
        Index ``k`` of the step at whose end the rule first failed (failure time
        ``times[k] + step_s``; ``-1``: at the run's start, ``times[0]``); ``None`` when safe.
    total_h : float
        Time the rule counts over the whole run [h]: warm samples, or steps without power.
    longest_h : float
        Longest single spell of that time [h].
    open_at_start : bool
        A spell is open at the start of the run (see the module docstring).
    open_at_end : bool
        A spell is still in progress at the end of the run.
    """

    safe: bool
    fail_step: int | None
    total_h: float
    longest_h: float
    open_at_start: bool
    open_at_end: bool


@dataclass(frozen=True)
class TemperatureSamples:
    """The ``n + 1`` temperature samples of a run of ``n`` steps: ``t_fr_c[0]`` (the step
    before the run), then ``t_fr_next_c`` (steps ``0 .. n-1``).

    Attributes
    ----------
    values : numpy.ndarray of float, shape (n + 1,)
        The readings, with unknown ones replaced by their estimate where there is one
        (NaN: unknown, no estimate). Shape ``(0,)`` for an empty run.
    nan_samples : int
        Readings that were NaN.
    estimated_samples : int
        Of those, the ones an estimate filled.
    """

    values: np.ndarray
    nan_samples: int
    estimated_samples: int

    def above(self, threshold_c: float) -> np.ndarray:
        """Samples above ``threshold_c``, an unknown one counting as above."""
        return ~(self.values <= threshold_c)  # NaN <= x is False: unknown is warm


def _as_bool_1d(x: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=bool)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    return a


def _as_float_1d(x: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    return a


def _us(seconds: float) -> int:
    # Integer microseconds: exact comparisons of sample counts x step with rule limits.
    return round(seconds * 1_000_000)


def _check_step(step_s: float) -> int:
    if not (np.isfinite(step_s) and step_s > 0):
        raise ValueError(f"step_s must be finite and > 0, got {step_s}")
    step_us = _us(step_s)
    if step_us <= 0:
        raise ValueError(f"step_s must be at least 1 microsecond, got {step_s}")
    return step_us


def temperature_samples(
    t_fr_c: ArrayLike,
    t_fr_next_c: ArrayLike,
    t_fr_est_c: ArrayLike | None = None,
    t_fr_next_est_c: ArrayLike | None = None,
) -> TemperatureSamples:
    """The run's temperature samples (module docstring, "Samples and durations").

    Parameters
    ----------
    t_fr_c, t_fr_next_c : array_like of float, shape (n,)
        Fridge temperature at the start and the end of each step [°C]; NaN: unknown. Only
        ``t_fr_c[0]`` is used of ``t_fr_c``.
    t_fr_est_c, t_fr_next_est_c : array_like of float, shape (n,), optional
        Estimates of the same (NaN: none), used only where the reading is NaN.

    Raises
    ------
    ValueError
        On arrays of different lengths.
    """
    t0 = _as_float_1d(t_fr_c, "t_fr_c")
    t1 = _as_float_1d(t_fr_next_c, "t_fr_next_c")
    if t0.shape != t1.shape:
        raise ValueError(f"t_fr_c and t_fr_next_c differ in length: {t0.size} != {t1.size}")
    readings = np.concatenate((t0[:1], t1))
    estimates = np.full(readings.shape, np.nan)
    for k, (est, name) in enumerate(((t_fr_est_c, "t_fr_est_c"),
                                     (t_fr_next_est_c, "t_fr_next_est_c"))):
        if est is None:
            continue
        e = _as_float_1d(est, name)
        if e.shape != t0.shape:
            raise ValueError(f"{name} must have the length of t_fr_c, {t0.size}, got {e.size}")
        if k == 0:
            estimates[:1] = e[:1]
        else:
            estimates[1:] = e
    unknown = np.isnan(readings)
    filled = unknown & ~np.isnan(estimates)
    values = np.where(filled, estimates, readings)
    return TemperatureSamples(values=values, nan_samples=int(unknown.sum()),
                              estimated_samples=int(filled.sum()))


def find_spells(mask: ArrayLike) -> np.ndarray:
    """Runs of consecutive ``True`` in a boolean array.

    Parameters
    ----------
    mask : array_like of bool, shape (n,)
        Values are cast with ``numpy.asarray(mask, dtype=bool)``.

    Returns
    -------
    numpy.ndarray of int64, shape (m, 2)
        One row per spell, in time order: ``[start index, length in samples]``. Spells
        are maximal, so two spells never touch (at least one ``False`` between them).
        Shape ``(0, 2)`` when there is no ``True``.
    """
    m = _as_bool_1d(mask, "mask")
    # Zero padding makes spells touching either end produce a rising and a falling edge.
    edges = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return np.column_stack((starts, ends - starts)).astype(np.int64, copy=False)


def longest_spell(mask: ArrayLike) -> tuple[int, int] | None:
    """Longest run of consecutive ``True``.

    Parameters
    ----------
    mask : array_like of bool, shape (n,)

    Returns
    -------
    tuple of (int, int) or None
        ``(start index, length in samples)`` of the longest spell, the earliest one on a
        tie; ``None`` when ``mask`` has no ``True``.
    """
    spells = find_spells(mask)
    if spells.shape[0] == 0:
        return None
    i = int(np.argmax(spells[:, 1]))  # argmax returns the first maximum: earliest on ties
    return int(spells[i, 0]), int(spells[i, 1])


def _longest_h(mask: np.ndarray, step_s: float) -> float:
    best = longest_spell(mask)
    return 0.0 if best is None else best[1] * step_s / 3600.0


def longest_above_band_h(t_fr_next_c: ArrayLike, step_s: float, t_high_c: float = 4.0) -> float:
    """Longest spell of consecutive samples above the band.

    Parameters
    ----------
    t_fr_next_c : array_like of float, shape (n,)
        Fridge temperature samples [°C]; NaN (unknown) counts as above.
    step_s : float
        Step length [s]; each sample stands for one step.
    t_high_c : float, default 4.0
        Top of the fridge band [°C]; a sample is above when ``t_fr_next_c > t_high_c``.

    Returns
    -------
    float
        Longest spell [h] = samples x ``step_s`` / 3600; 0.0 when there is none.
    """
    _check_step(step_s)
    t = _as_float_1d(t_fr_next_c, "t_fr_next_c")
    return _longest_h(~(t <= t_high_c), step_s)


def _not_served(needed: ArrayLike, powered: ArrayLike) -> np.ndarray:
    nd = _as_bool_1d(needed, "needed")
    pw = _as_bool_1d(powered, "powered")
    if nd.shape != pw.shape:
        raise ValueError(f"needed and powered differ in length: {nd.size} != {pw.size}")
    return nd & ~pw


def longest_not_served_h(needed: ArrayLike, powered: ArrayLike, step_s: float) -> float:
    """Longest spell of consecutive steps in which the fridge needed power and got none.

    Parameters
    ----------
    needed : array_like of bool, shape (n,)
        The fridge needed power in the step.
    powered : array_like of bool, shape (n,)
        The compressor got power in the step.
    step_s : float
        Step length [s].

    Returns
    -------
    float
        Longest spell of ``needed & ~powered`` [h]; 0.0 when there is none.
    """
    _check_step(step_s)
    return _longest_h(_not_served(needed, powered), step_s)


def without_power(needed: ArrayLike, powered: ArrayLike, available: ArrayLike) -> np.ndarray:
    """Steps the CDC rule counts as without power: ``~available | (needed & ~powered)``
    (module docstring, "Without power")."""
    ns = _not_served(needed, powered)
    av = _as_bool_1d(available, "available")
    if av.shape != ns.shape:
        raise ValueError(f"available and needed differ in length: {av.size} != {ns.size}")
    return ~av | ns


def _verdict(mask: np.ndarray, step_s: float, samples_to_fail: int, first_index: int
             ) -> RuleVerdict:
    # Time adds up over the run: the rule fails at the samples_to_fail-th True sample.
    hits = np.flatnonzero(np.cumsum(mask) >= samples_to_fail)
    fail_step = None if hits.size == 0 else int(hits[0]) + first_index
    return RuleVerdict(
        safe=fail_step is None,
        fail_step=fail_step,
        total_h=int(mask.sum()) * step_s / 3600.0,
        longest_h=_longest_h(mask, step_s),
        open_at_start=bool(mask.size and mask[0]),
        open_at_end=bool(mask.size and mask[-1]),
    )


def _usda(samples: TemperatureSamples, step_s: float, rules: FoodSafetyRules) -> RuleVerdict:
    step_us = _check_step(step_s)
    # Smallest m with m * step > limit: strict inequality, exact in integers.
    samples_to_fail = _us(rules.usda_max_h * 3600.0) // step_us + 1
    # Sample 0 is t_fr_c[0], the step before the run: index j is the end of step j - 1.
    return _verdict(samples.above(rules.usda_temp_c), step_s, samples_to_fail, -1)


def usda_verdict(
    t_fr_c: ArrayLike,
    t_fr_next_c: ArrayLike,
    step_s: float,
    rules: FoodSafetyRules = DEFAULT_RULES,
    *,
    t_fr_est_c: ArrayLike | None = None,
    t_fr_next_est_c: ArrayLike | None = None,
) -> RuleVerdict:
    """USDA / FoodSafety.gov rule: more than 2 h above 40 °F (4.444 °C) in all fails.

    Parameters
    ----------
    t_fr_c : array_like of float, shape (n,)
        Fridge temperature at the start of each step [°C]; only ``t_fr_c[0]`` is used, as
        the sample of the step before the run.
    t_fr_next_c : array_like of float, shape (n,)
        Fridge temperature at the end of each step [°C].
    step_s : float
        Step length [s].
    rules : FoodSafetyRules, optional
        ``usda_temp_c`` [°C] and ``usda_max_h`` [h].
    t_fr_est_c, t_fr_next_est_c : array_like of float, shape (n,), optional
        Estimates used where a reading is NaN; a NaN without one counts as warm.

    Returns
    -------
    RuleVerdict
        Fails when the ``n + 1`` samples hold ``m`` samples above ``usda_temp_c`` with
        ``m * step_s > usda_max_h * 3600`` (strictly: exactly 2 h is safe), whether or not
        they are consecutive. The failure is at the end of the step of the ``m``-th warm
        sample, ``m = floor(limit / step) + 1`` (``m = 13`` for 2 h and 10 min steps).
    """
    samples = temperature_samples(t_fr_c, t_fr_next_c, t_fr_est_c, t_fr_next_est_c)
    return _usda(samples, step_s, rules)


def cdc_verdict(
    needed: ArrayLike,
    powered: ArrayLike,
    available: ArrayLike,
    step_s: float,
    rules: FoodSafetyRules = DEFAULT_RULES,
) -> RuleVerdict:
    """CDC rule (the paper's): 4 h or more without power in all fails.

    Parameters
    ----------
    needed, powered : array_like of bool, shape (n,)
        As in :func:`longest_not_served_h`.
    available : array_like of bool, shape (n,)
        The fridge could have had power in the step (the bus up, the energy there).
    step_s : float
        Step length [s].
    rules : FoodSafetyRules, optional
        ``cdc_max_no_power_h`` [h].

    Returns
    -------
    RuleVerdict
        Over the steps of :func:`without_power`: fails when ``m`` of them have
        ``m * step_s >= cdc_max_no_power_h * 3600`` (exactly 4 h fails), whether or not
        they are consecutive. The failure is at the end of the ``m``-th such step,
        ``m = max(1, ceil(limit / step))`` (``m = 24`` for 4 h and 10 min steps).
    """
    step_us = _check_step(step_s)
    off = without_power(needed, powered, available)
    # Smallest m >= 1 with m * step >= limit (a zero-length spell cannot fail).
    samples_to_fail = max(1, -(-_us(rules.cdc_max_no_power_h * 3600.0) // step_us))
    return _verdict(off, step_s, samples_to_fail, 0)


def _failure_iso(times: pd.DatetimeIndex, k: int | None, step_s: float) -> str | None:
    if k is None:
        return None
    return (times[0] if k < 0 else times[k] + pd.Timedelta(seconds=step_s)).isoformat()


def food_safety_metrics(
    times: pd.DatetimeIndex,
    t_fr_c: ArrayLike,
    t_fr_next_c: ArrayLike,
    needed: ArrayLike,
    powered: ArrayLike,
    available: ArrayLike,
    step_s: float,
    t_high_c: float = 4.0,
    rules: FoodSafetyRules = DEFAULT_RULES,
    *,
    t_fr_est_c: ArrayLike | None = None,
    t_fr_next_est_c: ArrayLike | None = None,
) -> dict[str, MetricValue]:
    """Food-safety metrics of one run, flat and JSON-serialisable.

    Parameters
    ----------
    times : pandas.DatetimeIndex, shape (n,)
        Step starts, timezone-aware (the failure times are ISO-8601 with offset).
    t_fr_c, t_fr_next_c : array_like of float, shape (n,)
        Fridge temperature at the start and the end of each step [°C]; NaN: unknown.
    needed, powered, available : array_like of bool, shape (n,)
        The fridge needed power; the compressor got power; it could have had power.
    step_s : float
        Step length [s].
    t_high_c : float, default 4.0
        Top of the fridge band [°C].
    rules : FoodSafetyRules, optional
        Rule thresholds.
    t_fr_est_c, t_fr_next_est_c : array_like of float, shape (n,), optional
        Estimates of the temperatures, used where a reading is NaN.

    Returns
    -------
    dict
        ``fridge_longest_above_band_h`` (float, h), ``fridge_above_band_open_at_start``,
        ``fridge_above_band_open_at_end`` (bool), ``fridge_longest_not_served_h`` (float,
        h: needed and not powered), ``fridge_not_served_open_at_start``,
        ``fridge_not_served_open_at_end`` (bool), ``fridge_temperature_nan_samples``
        (int: unknown readings of the ``n + 1`` samples), ``fridge_temperature_estimated_samples``
        (int: of those, filled by an estimate; the rest counted warm),
        ``food_total_above_usda_h``, ``food_longest_above_usda_h`` (float, h),
        ``food_safe_usda`` (bool), ``food_unsafe_since_usda`` (ISO-8601 str or None),
        ``food_usda_open_at_start``, ``food_usda_open_at_end`` (bool),
        ``food_total_without_power_h``, ``food_longest_without_power_h`` (float, h),
        ``food_safe_cdc`` (bool), ``food_unsafe_since_cdc`` (ISO-8601 str or None),
        ``food_cdc_open_at_start``, ``food_cdc_open_at_end`` (bool).

    Raises
    ------
    ValueError
        On arrays of different lengths, naive ``times``, or a non-positive step.
    """
    times = pd.DatetimeIndex(times)
    if times.tz is None:
        raise ValueError("times must be timezone-aware")
    _check_step(step_s)
    t0 = _as_float_1d(t_fr_c, "t_fr_c")
    t1 = _as_float_1d(t_fr_next_c, "t_fr_next_c")
    nd = _as_bool_1d(needed, "needed")
    pw = _as_bool_1d(powered, "powered")
    av = _as_bool_1d(available, "available")
    lengths = {len(times), t0.size, t1.size, nd.size, pw.size, av.size}
    if len(lengths) != 1:
        raise ValueError(
            "times, t_fr_c, t_fr_next_c, needed, powered and available must have one length, "
            f"got {len(times)}, {t0.size}, {t1.size}, {nd.size}, {pw.size}, {av.size}"
        )
    samples = temperature_samples(t0, t1, t_fr_est_c, t_fr_next_est_c)
    usda = _usda(samples, step_s, rules)
    cdc = cdc_verdict(nd, pw, av, step_s, rules)
    above_band = samples.above(t_high_c)
    not_served = _not_served(nd, pw)
    return {
        "fridge_longest_above_band_h": _longest_h(above_band, step_s),
        "fridge_above_band_open_at_start": bool(above_band.size and above_band[0]),
        "fridge_above_band_open_at_end": bool(above_band.size and above_band[-1]),
        "fridge_longest_not_served_h": _longest_h(not_served, step_s),
        "fridge_not_served_open_at_start": bool(not_served.size and not_served[0]),
        "fridge_not_served_open_at_end": bool(not_served.size and not_served[-1]),
        "fridge_temperature_nan_samples": samples.nan_samples,
        "fridge_temperature_estimated_samples": samples.estimated_samples,
        "food_total_above_usda_h": usda.total_h,
        "food_longest_above_usda_h": usda.longest_h,
        "food_safe_usda": usda.safe,
        "food_unsafe_since_usda": _failure_iso(times, usda.fail_step, step_s),
        "food_usda_open_at_start": usda.open_at_start,
        "food_usda_open_at_end": usda.open_at_end,
        "food_total_without_power_h": cdc.total_h,
        "food_longest_without_power_h": cdc.longest_h,
        "food_safe_cdc": cdc.safe,
        "food_unsafe_since_cdc": _failure_iso(times, cdc.fail_step, step_s),
        "food_cdc_open_at_start": cdc.open_at_start,
        "food_cdc_open_at_end": cdc.open_at_end,
    }
