"""Food safety of the refrigerator through an outage: warm spells, unpowered spells and
the verdict of two published rules.

A run is described per step ``k`` (step start ``times[k]``, end ``times[k] + step_s``) by

* ``t_fr_c[k]``: fridge temperature at the start of the step [°C];
* ``t_fr_next_c[k]``: fridge temperature at the end of the step [°C] (= ``t_fr_c[k + 1]``);
* ``needed[k]``: the fridge needed power during the step;
* ``powered[k]``: the compressor got power during the step.

Conventions
-----------
Samples and durations
    As in :mod:`resilient_hems.metrics`, the step-end temperature ``t_fr_next_c[k]``
    stands for the whole step ``k``: a spell of ``n`` consecutive step-end samples above a
    threshold lasts ``n * step_s`` seconds and covers ``[times[s], times[s] + n * step_s]``
    where ``s`` is its first index. A spell of not-served steps (``needed & ~powered``) is
    counted the same way.
Duration comparisons
    Durations are compared with the rule limits in integer microseconds
    (``round(seconds * 1e6)``), never in floating-point hours, so 12 samples of 600 s are
    exactly 2 h and "more than 2 h" is not triggered by rounding noise.
Failure time
    A rule fails at the **end of the step at which the spell's duration first met the
    failing condition**: for a spell starting at index ``s`` and needing ``m`` samples to
    fail, the failure time is ``times[s + m - 1] + step_s`` (= ``times[s] + m * step_s``).
    USDA (``duration > 2 h``, 10-min steps): ``m = 13``, i.e. 2 h 10 min after the spell
    began. CDC (``duration >= 4 h``): ``m = 24``, i.e. exactly 4 h after it began. The
    earliest failure over all spells is reported.
Spell open at the start of the run
    If the fridge is already above a threshold at the start (``t_fr_c[0] > threshold``), a
    warm spell began before the run. Its start is taken as the run's start (the first
    step), so its length, and any verdict it drives, is a lower bound (a failure time from
    it is an upper bound), and ``open_at_start`` is set. If the fridge then cools within
    step 0 (``t_fr_next_c[0]`` not above), no sample of that spell lies in the run, it
    counts for nothing, but the flag is still set because the history is unknown. For
    not-served spells there is no pre-run data at all: ``open_at_start`` only says the
    spell begins at step 0 (in this package the run starts at the outage, when the fridge
    still had grid power, so it is then not a truncation).
Spell open at the end of the run
    A spell still in progress at the last step is counted to the end of the run, a lower
    bound of its length, and ``open_at_end`` is set: a "safe" verdict is then provisional.
Empty run
    No steps: no spells, longest spells of 0 h, both rules safe, no failure time, all
    flags ``False``.
NaN temperatures
    NaN means unknown and is treated as **not above** any threshold (``NaN > x`` is
    ``False``). A NaN inside a warm spell therefore splits it, so spell lengths and the
    USDA verdict are lower bounds whenever NaNs are present; the count of NaN samples is
    reported so the caller can tell. ``needed`` and ``powered`` are booleans (cast with
    ``numpy.asarray(..., dtype=bool)``); they have no "unknown" value.

Rule sources
------------
* USDA, FoodSafety.gov, "Food Safety During Power Outage": discard refrigerated
  perishable food that has been above 40 °F (4.4 °C) for more than 2 hours.
* CDC, "Keep Food Safe After a Disaster or Emergency" (the rule cited by the paper):
  a refrigerator keeps food safe for up to 4 hours without power; perishable food should
  be thrown out after 4 hours or more without power.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

__all__ = [
    "DEFAULT_RULES",
    "FoodSafetyRules",
    "RuleVerdict",
    "cdc_verdict",
    "find_spells",
    "food_safety_metrics",
    "longest_above_band_h",
    "longest_not_served_h",
    "longest_spell",
    "usda_verdict",
]

MetricValue = float | int | bool | str | None


@dataclass(frozen=True)
class FoodSafetyRules:
    """Thresholds of the food-safety rules.

    Parameters
    ----------
    usda_temp_c : float, default 4.4
        Temperature above which food is at risk [°C]. 40 °F (4.4 °C), USDA /
        FoodSafety.gov, "Food Safety During Power Outage".
    usda_max_h : float, default 2.0
        A spell above ``usda_temp_c`` lasting *more than* this fails [h]. 2 h, same source.
    cdc_max_no_power_h : float, default 4.0
        A spell without power lasting this *or more* fails [h]. 4 h, CDC, "Keep Food Safe
        After a Disaster or Emergency" (the rule used in the paper).
    """

    usda_temp_c: float = 4.4
    usda_max_h: float = 2.0
    cdc_max_no_power_h: float = 4.0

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
        No spell met the rule's failing condition within the run.
    fail_step : int or None
        Index ``k`` of the step at whose end the rule first failed (failure time
        ``times[k] + step_s``); ``None`` when safe.
    longest_h : float
        Longest spell the rule looks at [h] (lower bound if a flag below is set).
    open_at_start : bool
        A spell may have begun before the run (see the module docstring).
    open_at_end : bool
        A spell is still in progress at the end of the run.
    """

    safe: bool
    fail_step: int | None
    longest_h: float
    open_at_start: bool
    open_at_end: bool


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
    """Longest spell of consecutive step-end samples above the band.

    Parameters
    ----------
    t_fr_next_c : array_like of float, shape (n,)
        Fridge temperature at the end of each step [°C]; NaN counts as not above.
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
    return _longest_h(t > t_high_c, step_s)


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


def _first_failure(mask: np.ndarray, samples_to_fail: int) -> int | None:
    spells = find_spells(mask)
    # Spells are in time order and disjoint, so the first long-enough one fails earliest.
    hits = np.flatnonzero(spells[:, 1] >= samples_to_fail)
    if hits.size == 0:
        return None
    return int(spells[hits[0], 0]) + samples_to_fail - 1


def usda_verdict(
    t_fr_c: ArrayLike,
    t_fr_next_c: ArrayLike,
    step_s: float,
    rules: FoodSafetyRules = DEFAULT_RULES,
) -> RuleVerdict:
    """USDA / FoodSafety.gov rule: above 40 °F (4.4 °C) for more than 2 h fails.

    Parameters
    ----------
    t_fr_c : array_like of float, shape (n,)
        Fridge temperature at the start of each step [°C]; only ``t_fr_c[0]`` is used, to
        detect a warm spell that began before the run.
    t_fr_next_c : array_like of float, shape (n,)
        Fridge temperature at the end of each step [°C]; NaN counts as not above.
    step_s : float
        Step length [s].
    rules : FoodSafetyRules, optional
        ``usda_temp_c`` [°C] and ``usda_max_h`` [h].

    Returns
    -------
    RuleVerdict
        Fails when ``n`` consecutive samples with ``t_fr_next_c > usda_temp_c`` have
        ``n * step_s > usda_max_h * 3600`` (strictly: exactly 2 h is safe). The failure is
        at the end of the step holding the first sample past the limit, i.e. the
        ``m``-th sample of the spell with ``m = floor(limit / step) + 1`` (``m = 13``
        for 2 h and 10 min steps).
    """
    step_us = _check_step(step_s)
    t0 = _as_float_1d(t_fr_c, "t_fr_c")
    t1 = _as_float_1d(t_fr_next_c, "t_fr_next_c")
    if t0.shape != t1.shape:
        raise ValueError(f"t_fr_c and t_fr_next_c differ in length: {t0.size} != {t1.size}")
    above = t1 > rules.usda_temp_c
    # Smallest m with m * step > limit: strict inequality, exact in integers.
    samples_to_fail = _us(rules.usda_max_h * 3600.0) // step_us + 1
    fail_step = _first_failure(above, samples_to_fail)
    return RuleVerdict(
        safe=fail_step is None,
        fail_step=fail_step,
        longest_h=_longest_h(above, step_s),
        open_at_start=bool(t0.size and t0[0] > rules.usda_temp_c),
        open_at_end=bool(above.size and above[-1]),
    )


def cdc_verdict(
    needed: ArrayLike,
    powered: ArrayLike,
    step_s: float,
    rules: FoodSafetyRules = DEFAULT_RULES,
) -> RuleVerdict:
    """CDC rule (the paper's): the fridge without power for 4 h or more fails.

    "Without power" is a not-served step: ``needed & ~powered``. A step in which the
    fridge did not need power does not extend the spell, since the food was held cold.

    Parameters
    ----------
    needed, powered, step_s
        As in :func:`longest_not_served_h`.
    rules : FoodSafetyRules, optional
        ``cdc_max_no_power_h`` [h].

    Returns
    -------
    RuleVerdict
        Fails when ``n`` consecutive not-served steps have
        ``n * step_s >= cdc_max_no_power_h * 3600`` (exactly 4 h fails). The failure is at
        the end of the step at which the spell reached the limit, the ``m``-th step with
        ``m = max(1, ceil(limit / step))`` (``m = 24`` for 4 h and 10 min steps).
    """
    step_us = _check_step(step_s)
    ns = _not_served(needed, powered)
    # Smallest m >= 1 with m * step >= limit (a zero-length spell cannot fail).
    samples_to_fail = max(1, -(-_us(rules.cdc_max_no_power_h * 3600.0) // step_us))
    fail_step = _first_failure(ns, samples_to_fail)
    return RuleVerdict(
        safe=fail_step is None,
        fail_step=fail_step,
        longest_h=_longest_h(ns, step_s),
        open_at_start=bool(ns.size and ns[0]),
        open_at_end=bool(ns.size and ns[-1]),
    )


def _step_end_iso(times: pd.DatetimeIndex, k: int | None, step_s: float) -> str | None:
    if k is None:
        return None
    return (times[k] + pd.Timedelta(seconds=step_s)).isoformat()


def food_safety_metrics(
    times: pd.DatetimeIndex,
    t_fr_c: ArrayLike,
    t_fr_next_c: ArrayLike,
    needed: ArrayLike,
    powered: ArrayLike,
    step_s: float,
    t_high_c: float = 4.0,
    rules: FoodSafetyRules = DEFAULT_RULES,
) -> dict[str, MetricValue]:
    """Food-safety metrics of one run, flat and JSON-serialisable.

    Parameters
    ----------
    times : pandas.DatetimeIndex, shape (n,)
        Step starts, timezone-aware (the failure times are ISO-8601 with offset).
    t_fr_c, t_fr_next_c : array_like of float, shape (n,)
        Fridge temperature at the start and the end of each step [°C].
    needed, powered : array_like of bool, shape (n,)
        The fridge needed power; the compressor got power.
    step_s : float
        Step length [s].
    t_high_c : float, default 4.0
        Top of the fridge band [°C].
    rules : FoodSafetyRules, optional
        Rule thresholds.

    Returns
    -------
    dict
        ``fridge_longest_above_band_h`` (float, h), ``fridge_above_band_open_at_start``,
        ``fridge_above_band_open_at_end`` (bool), ``fridge_longest_not_served_h``
        (float, h), ``fridge_not_served_open_at_start``, ``fridge_not_served_open_at_end``
        (bool; they are the CDC rule's flags too), ``fridge_temperature_nan_samples``
        (int), ``food_longest_above_usda_h`` (float, h), ``food_safe_usda`` (bool),
        ``food_unsafe_since_usda`` (ISO-8601 str or None), ``food_usda_open_at_start``,
        ``food_usda_open_at_end`` (bool), ``food_safe_cdc`` (bool),
        ``food_unsafe_since_cdc`` (ISO-8601 str or None).

    Raises
    ------
    ValueError
        On arrays of different lengths, naive ``times``, or a non-positive step.
    """
    times = pd.DatetimeIndex(times)
    if times.tz is None:
        raise ValueError("times must be timezone-aware")
    t0 = _as_float_1d(t_fr_c, "t_fr_c")
    t1 = _as_float_1d(t_fr_next_c, "t_fr_next_c")
    nd = _as_bool_1d(needed, "needed")
    pw = _as_bool_1d(powered, "powered")
    lengths = {len(times), t0.size, t1.size, nd.size, pw.size}
    if len(lengths) != 1:
        raise ValueError(
            "times, t_fr_c, t_fr_next_c, needed and powered must have one length, got "
            f"{len(times)}, {t0.size}, {t1.size}, {nd.size}, {pw.size}"
        )
    usda = usda_verdict(t0, t1, step_s, rules)
    cdc = cdc_verdict(nd, pw, step_s, rules)
    above_band = t1 > t_high_c
    return {
        "fridge_longest_above_band_h": longest_above_band_h(t1, step_s, t_high_c),
        "fridge_above_band_open_at_start": bool(t0.size and t0[0] > t_high_c),
        "fridge_above_band_open_at_end": bool(above_band.size and above_band[-1]),
        "fridge_longest_not_served_h": cdc.longest_h,
        "fridge_not_served_open_at_start": cdc.open_at_start,
        "fridge_not_served_open_at_end": cdc.open_at_end,
        "fridge_temperature_nan_samples": int(np.isnan(t1).sum()),
        "food_longest_above_usda_h": usda.longest_h,
        "food_safe_usda": usda.safe,
        "food_unsafe_since_usda": _step_end_iso(times, usda.fail_step, step_s),
        "food_usda_open_at_start": usda.open_at_start,
        "food_usda_open_at_end": usda.open_at_end,
        "food_safe_cdc": cdc.safe,
        "food_unsafe_since_cdc": _step_end_iso(times, cdc.fail_step, step_s),
    }
