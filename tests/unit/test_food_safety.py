"""Food-safety time, spells and verdicts against hand-made series and hand-computed times.

All series use 10-min steps starting 2024-07-01 00:00 UTC, so the end of step k is
00:00 + (k + 1) x 10 min. Warm samples are 6.0 °C (above 4.0 and 40 °F), cool ones 3.0 °C.
A pattern is one letter per step-end sample ('c' cool, 'w' warm, 'n' NaN); the first
reading ``t_fr_c[0]`` (``initial``) is the sample of the step before the run.
"""

import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from resilient_hems.config import ScenarioConfig
from resilient_hems.food_safety import (
    DEFAULT_RULES,
    USDA_TEMP_C,
    FoodSafetyRules,
    cdc_verdict,
    find_spells,
    food_safety_metrics,
    longest_above_band_h,
    longest_not_served_h,
    longest_spell,
    usda_verdict,
)

STEP = 600
WARM, COOL = 6.0, 3.0
VALUES = {"c": COOL, "w": WARM, "n": math.nan}


def _times(n: int, tz: str = "UTC") -> pd.DatetimeIndex:
    return pd.date_range("2024-07-01 00:00", periods=n, freq="10min", tz=tz)


def _temps(pattern: str, initial: float = COOL) -> tuple[np.ndarray, np.ndarray]:
    """'c'/'w'/'n' per step-end sample (cool, warm, NaN); returns (t_fr_c, t_fr_next_c)."""
    t_next = np.array([VALUES[ch] for ch in pattern], dtype=float)
    t_start = np.concatenate(([initial], t_next[:-1])) if t_next.size else np.array([])
    return t_start, t_next


def _temp_metrics(pattern: str, initial: float = COOL, **estimates) -> dict:
    t0, t1 = _temps(pattern, initial)
    n = t1.size
    on = np.ones(n, bool)
    # The fridge always powered: only the temperature rule can fail.
    return food_safety_metrics(_times(n), t0, t1, on, on, on, STEP, **estimates)


def _power_metrics(needed: np.ndarray, powered: np.ndarray,
                   available: np.ndarray | None = None) -> dict:
    n = needed.size
    t = np.full(n, COOL)
    available = np.ones(n, bool) if available is None else available
    return food_safety_metrics(_times(n), t, t, needed, powered, available, STEP)


# --- spell finder ----------------------------------------------------------------------


def test_find_spells_by_hand():
    mask = [True, True, False, True, False, False, True, True, True]
    assert find_spells(mask).tolist() == [[0, 2], [3, 1], [6, 3]]
    assert longest_spell(mask) == (6, 3)


def test_find_spells_empty_and_all_false_and_all_true():
    assert find_spells([]).shape == (0, 2)
    assert find_spells([False, False]).shape == (0, 2)
    assert longest_spell([False]) is None
    assert find_spells([True] * 5).tolist() == [[0, 5]]


def test_longest_spell_tie_is_the_earliest():
    assert longest_spell([True, True, False, True, True]) == (0, 2)


def _brute_longest(mask: list[bool]) -> tuple[int, int] | None:
    best: tuple[int, int] | None = None
    run_start, run_len = 0, 0
    for i, v in enumerate(mask):
        if v:
            if run_len == 0:
                run_start = i
            run_len += 1
            if best is None or run_len > best[1]:
                best = (run_start, run_len)
        else:
            run_len = 0
    return best


@given(st.lists(st.booleans(), max_size=200))
def test_spell_finder_properties(mask):
    spells = find_spells(mask)
    starts, lengths = spells[:, 0], spells[:, 1]
    assert int(lengths.sum()) == sum(mask)
    assert (lengths >= 1).all()
    # Never touching: at least one False between consecutive spells.
    assert (starts[1:] > starts[:-1] + lengths[:-1]).all()
    arr = np.array(mask, dtype=bool)
    for s, n in spells:
        assert arr[s : s + n].all()
        assert s == 0 or not arr[s - 1]
        assert s + n == arr.size or not arr[s + n]
    assert longest_spell(mask) == _brute_longest(mask)


# --- longest spells --------------------------------------------------------------------


def test_longest_above_band_uses_strict_inequality_and_step_length():
    # 4.0 is on the band top, not above it: spells are [4.1, 5] and [6, 7, 8].
    t = [4.1, 5.0, 4.0, 6.0, 7.0, 8.0, 3.0]
    assert longest_above_band_h(t, STEP) == pytest.approx(0.5)
    assert longest_above_band_h(t, STEP, t_high_c=5.5) == pytest.approx(0.5)
    assert longest_above_band_h(t, 3600, t_high_c=7.5) == 1.0
    # unknown counts as above: [6, 7, 8, NaN]
    assert longest_above_band_h([*t[:-1], math.nan], STEP) == pytest.approx(4 / 6)


def test_longest_not_served_needs_both_need_and_no_power():
    needed = np.array([1, 1, 1, 0, 1, 1], bool)
    powered = np.array([0, 0, 1, 0, 0, 0], bool)
    # Not served: steps 0, 1 and 4, 5; step 3 is unpowered but not needed.
    assert longest_not_served_h(needed, powered, STEP) == pytest.approx(20 / 60)


# --- the threshold ----------------------------------------------------------------------


def test_forty_fahrenheit_is_four_point_four_four_four_celsius():
    assert USDA_TEMP_C == (40 - 32) * 5 / 9
    assert round(USDA_TEMP_C, 12) == 4.444444444444
    assert FoodSafetyRules().usda_temp_c == USDA_TEMP_C
    # one source of the defaults: the scenario's [food_safety] is the module's rules
    assert ScenarioConfig().food_safety.rules() == DEFAULT_RULES


def test_usda_threshold_is_above_forty_fahrenheit_not_the_band_top():
    # 4.2 °C is above the band (4.0) but not above 40 °F: 3 h of it is USDA-safe.
    on = np.ones(18, bool)

    def run(temp_c: float) -> dict:
        t = np.full(18, temp_c)
        t0 = np.concatenate(([COOL], t[:-1]))  # cool when the run starts
        return food_safety_metrics(_times(18), t0, t, on, on, on, STEP)

    m = run(4.2)
    assert m["fridge_longest_above_band_h"] == 3.0
    assert m["food_total_above_usda_h"] == 0.0
    assert m["food_safe_usda"] is True
    # 4.43 °C was above "4.4" but is below 40 °F = 4.444 °C: 3 h of it is still safe
    assert run(4.43)["food_safe_usda"] is True
    assert run(4.45)["food_safe_usda"] is False
    assert run(4.45)["food_total_above_usda_h"] == 3.0


# --- USDA rule -------------------------------------------------------------------------


def test_usda_exactly_two_hours_is_safe():
    m = _temp_metrics("cc" + "w" * 12 + "cc")
    assert m["food_total_above_usda_h"] == 2.0
    assert m["food_longest_above_usda_h"] == 2.0
    assert m["food_safe_usda"] is True
    assert m["food_unsafe_since_usda"] is None


def test_usda_one_hour_fifty_is_safe():
    m = _temp_metrics("cc" + "w" * 11 + "cc")
    assert m["food_longest_above_usda_h"] == pytest.approx(110 / 60)
    assert m["food_safe_usda"] is True


def test_usda_two_hours_ten_fails_at_the_end_of_its_thirteenth_step():
    # Warm from step 3 (00:30); 2 h 10 min later is 02:40, the end of step 15.
    m = _temp_metrics("ccc" + "w" * 13 + "cc")
    assert m["food_safe_usda"] is False
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:40:00+00:00"
    assert m["food_usda_open_at_start"] is False
    assert m["food_usda_open_at_end"] is False
    # A longer spell failed at the same moment: the failure is when the limit was passed.
    m = _temp_metrics("ccc" + "w" * 20 + "cc")
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:40:00+00:00"


def test_usda_fails_at_the_thirteenth_warm_sample_of_the_run():
    # Warm at steps 1-13 (from 00:10): the 13th warm sample ends step 13 = 02:20.
    v = usda_verdict(*_temps("c" + "w" * 13 + "c" + "w" * 13), STEP)
    assert v.fail_step == 13
    assert v.total_h == pytest.approx(26 / 6)
    assert v.longest_h == pytest.approx(13 / 6)


def test_usda_two_ninety_minute_spells_split_by_one_cool_step_add_up_to_three_hours():
    # Issue 18: one cool sample used to reset the count, two "safe" 1.5-h spells.
    m = _temp_metrics("w" * 9 + "c" + "w" * 9)
    assert m["food_total_above_usda_h"] == 3.0
    assert m["food_longest_above_usda_h"] == 1.5
    assert m["food_safe_usda"] is False
    # 9 warm samples at steps 0-8, the 13th at step 13 (after the cool step 9): 02:20
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:20:00+00:00"


def test_usda_three_spells_of_one_hour_fifty_are_five_and_a_half_hours():
    # Issue 18: three 1 h 50 spells, each under 2 h, separated by one cool sample.
    m = _temp_metrics("w" * 11 + "c" + "w" * 11 + "c" + "w" * 11)
    assert m["food_total_above_usda_h"] == pytest.approx(5.5)
    assert m["food_longest_above_usda_h"] == pytest.approx(110 / 60)
    assert m["food_safe_usda"] is False
    # warm samples 1-11 at steps 0-10, 12th and 13th at steps 12, 13: fails at 02:20
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:20:00+00:00"


def test_usda_spell_open_at_the_end_of_the_run():
    # Warm from step 2 (00:20) to the end: fails at 00:20 + 2 h 10 = 02:30.
    m = _temp_metrics("cc" + "w" * 13)
    assert m["food_safe_usda"] is False
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:30:00+00:00"
    assert m["food_usda_open_at_end"] is True
    assert m["fridge_above_band_open_at_end"] is True
    # Still warm at the end but short: safe as far as the run shows, and flagged.
    m = _temp_metrics("cccc" + "w" * 6)
    assert m["food_safe_usda"] is True
    assert m["food_longest_above_usda_h"] == 1.0
    assert m["food_usda_open_at_end"] is True


def test_usda_fridge_warm_at_the_start_with_two_hours_above_in_the_run_fails():
    # Issue 18: warm at the start, then 2 h above 40 °F inside the run (12 samples): with
    # the time before the run (one step, the sample t_fr_c[0]) it is more than 2 h.
    m = _temp_metrics("w" * 12 + "c", initial=WARM)
    assert m["food_safe_usda"] is False
    assert m["food_total_above_usda_h"] == pytest.approx(13 / 6)
    # the 13th warm sample is the 12th of the run, step 11's: 02:00
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:00:00+00:00"
    assert m["food_usda_open_at_start"] is True
    assert m["fridge_above_band_open_at_start"] is True
    assert m["food_usda_open_at_end"] is False


def test_warm_before_the_run_but_cooled_in_the_first_step_counts_one_step():
    m = _temp_metrics("cccc", initial=WARM)
    assert m["food_usda_open_at_start"] is True
    assert m["food_total_above_usda_h"] == pytest.approx(1 / 6)
    assert m["food_safe_usda"] is True
    # the pre-run step alone can fail a short limit: at the run's start
    t0, t1 = _temps("cccc", initial=WARM)
    v = usda_verdict(t0, t1, STEP, FoodSafetyRules(usda_max_h=0.0))
    assert v.fail_step == -1
    on = np.ones(4, bool)
    m = food_safety_metrics(_times(4), t0, t1, on, on, on, STEP, rules=FoodSafetyRules(
        usda_max_h=0.0))
    assert m["food_unsafe_since_usda"] == "2024-07-01T00:00:00+00:00"


def test_usda_unknown_reading_counts_as_warm():
    # Issue 18: one missing reading in a 3-h warm spell split it into two "safe" spells.
    m = _temp_metrics("w" * 9 + "n" + "w" * 8)
    assert m["fridge_temperature_nan_samples"] == 1
    assert m["fridge_temperature_estimated_samples"] == 0
    assert m["food_total_above_usda_h"] == 3.0
    assert m["food_longest_above_usda_h"] == 3.0
    assert m["food_safe_usda"] is False
    # 12 warm samples and a NaN counted warm: the 13th ends step 13, unsafe at 02:20
    m = _temp_metrics("c" + "w" * 6 + "n" + "w" * 6 + "c")
    assert m["food_safe_usda"] is False
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:20:00+00:00"
    # An unknown initial temperature opens a spell at the start.
    m = _temp_metrics("wcc", initial=math.nan)
    assert m["food_usda_open_at_start"] is True
    assert m["fridge_above_band_open_at_start"] is True
    assert m["fridge_temperature_nan_samples"] == 1


def test_usda_an_estimate_fills_an_unknown_reading_and_is_counted():
    pattern = "c" + "w" * 6 + "n" + "w" * 6 + "c"
    n = len(pattern)
    cool_guess = np.full(n, np.nan)
    cool_guess[7] = COOL  # the estimate of the missing step-end sample
    m = _temp_metrics(pattern, t_fr_next_est_c=cool_guess)
    assert m["fridge_temperature_nan_samples"] == 1
    assert m["fridge_temperature_estimated_samples"] == 1
    assert m["food_total_above_usda_h"] == 2.0
    assert m["food_safe_usda"] is True
    # an estimate is used only where the reading is unknown
    m = _temp_metrics(pattern, t_fr_next_est_c=np.full(n, COOL))
    assert m["food_total_above_usda_h"] == 2.0
    # a warm estimate keeps it warm; an estimate of the first reading is used too
    warm_guess = np.where(np.isnan(cool_guess), np.nan, WARM)
    assert _temp_metrics(pattern, t_fr_next_est_c=warm_guess)["food_safe_usda"] is False
    m = _temp_metrics("ccc", initial=math.nan, t_fr_est_c=np.full(3, COOL))
    assert m["food_usda_open_at_start"] is False
    assert m["fridge_temperature_estimated_samples"] == 1


def test_durations_are_compared_exactly_not_by_adding_float_hours():
    # 0.1 h steps: 0.1 + 0.1 + 0.1 > 0.3 in floats, yet 3 steps are exactly 0.3 h.
    rules = FoodSafetyRules(usda_max_h=0.3, cdc_max_no_power_h=0.3)
    assert usda_verdict(*_temps("www"), 360, rules).safe is True
    assert usda_verdict(*_temps("wwww"), 360, rules).fail_step == 3
    on = np.ones(3, bool)
    assert cdc_verdict(on, ~on, on, 360, rules).fail_step == 2
    assert cdc_verdict(on[:2], ~on[:2], on[:2], 360, rules).safe is True


# --- CDC rule --------------------------------------------------------------------------


def test_cdc_exactly_four_hours_without_power_fails_when_it_reaches_four_hours():
    # Not served from step 2 (00:20) for 24 steps: 4 h is reached at 04:20.
    needed = np.ones(30, bool)
    powered = np.ones(30, bool)
    powered[2:26] = False
    m = _power_metrics(needed, powered)
    assert m["fridge_longest_not_served_h"] == 4.0
    assert m["food_total_without_power_h"] == 4.0
    assert m["food_safe_cdc"] is False
    assert m["food_unsafe_since_cdc"] == "2024-07-01T04:20:00+00:00"
    assert m["food_cdc_open_at_start"] is False
    assert m["food_cdc_open_at_end"] is False


def test_cdc_three_hours_fifty_without_power_is_safe():
    needed = np.ones(30, bool)
    powered = np.ones(30, bool)
    powered[2:25] = False
    m = _power_metrics(needed, powered)
    assert m["food_total_without_power_h"] == pytest.approx(230 / 60)
    assert m["food_safe_cdc"] is True
    assert m["food_unsafe_since_cdc"] is None


def test_cdc_a_step_without_need_pauses_the_count_and_does_not_reset_it():
    needed = np.ones(30, bool)
    needed[14] = False  # the fridge was cold enough, and the energy was there
    m = _power_metrics(needed, np.zeros(30, bool))
    assert m["fridge_longest_not_served_h"] == pytest.approx(150 / 60)
    assert m["food_longest_without_power_h"] == pytest.approx(150 / 60)
    assert m["food_total_without_power_h"] == pytest.approx(290 / 60)
    # 14 steps (0-13), then the 24th step without power is step 24: 04:10
    assert m["food_safe_cdc"] is False
    assert m["food_unsafe_since_cdc"] == "2024-07-01T04:10:00+00:00"
    assert m["food_cdc_open_at_start"] is True
    assert m["food_cdc_open_at_end"] is True


def test_cdc_counts_the_bus_down_while_the_fridge_was_cold_and_did_not_need_power():
    # Issue 18: no energy from step 2 for 24 steps; the fridge never needed to run.
    n = 30
    off = np.zeros(n, bool)
    available = np.ones(n, bool)
    available[2:26] = False
    m = _power_metrics(off, off, available)
    assert m["fridge_longest_not_served_h"] == 0.0
    assert m["food_total_without_power_h"] == 4.0
    assert m["food_longest_without_power_h"] == 4.0
    assert m["food_safe_cdc"] is False
    assert m["food_unsafe_since_cdc"] == "2024-07-01T04:20:00+00:00"


def test_cdc_does_not_count_a_controller_keeping_a_cold_fridge_idle():
    # The energy was there all day; the fridge was cold and left idle by choice.
    off = np.zeros(144, bool)
    m = _power_metrics(off, off, np.ones(144, bool))
    assert m["food_total_without_power_h"] == 0.0
    assert m["food_safe_cdc"] is True
    assert m["food_cdc_open_at_end"] is False


# --- properties ------------------------------------------------------------------------


patterns = st.text(alphabet="cwn", min_size=1, max_size=60)
limits = st.sampled_from([0.0, 0.5, 1.0, 2.0, 4.0])


def _usda_of_samples(samples: str, limit_h: float):
    """USDA verdict of a run given as all its samples, t_fr_c[0] first."""
    return usda_verdict(*_temps(samples[1:], VALUES[samples[0]]), STEP,
                        FoodSafetyRules(usda_max_h=limit_h))


@given(samples=patterns.filter(lambda p: len(p) >= 2), at=st.integers(0, 60),
       inserted=st.sampled_from("cn"), limit_h=limits)
def test_inserting_a_cool_or_unknown_sample_never_makes_unsafe_food_safe(
        samples, at, inserted, limit_h):
    before = _usda_of_samples(samples, limit_h)
    assert before.total_h >= before.longest_h
    at = min(at, len(samples))
    after = _usda_of_samples(samples[:at] + inserted + samples[at:], limit_h)
    assert after.total_h >= after.longest_h
    if not before.safe:
        assert not after.safe
    # and a reading lost (made unknown) never does either
    lost = _usda_of_samples(samples[: at - 1] + "n" + samples[at:] if at else
                            "n" + samples[1:], limit_h)
    if not before.safe:
        assert not lost.safe


@given(st.lists(st.tuples(st.booleans(), st.booleans(), st.booleans()), min_size=1,
                max_size=80), st.integers(0, 79), limits)
def test_cdc_total_is_at_least_the_longest_and_losing_power_never_helps(steps, at, limit_h):
    needed, powered, available = (np.array(x, bool) for x in zip(*steps, strict=True))
    rules = FoodSafetyRules(cdc_max_no_power_h=limit_h)
    v = cdc_verdict(needed, powered, available, STEP, rules)
    assert v.total_h >= v.longest_h
    at = min(at, needed.size - 1)
    available[at] = False
    worse = cdc_verdict(needed, powered, available, STEP, rules)
    assert worse.total_h >= v.total_h
    if not v.safe:
        assert not worse.safe and worse.fail_step <= v.fail_step


# --- entry point -----------------------------------------------------------------------


def test_empty_run():
    empty = np.array([])
    none = empty.astype(bool)
    m = food_safety_metrics(_times(0), empty, empty, none, none, none, STEP)
    assert m == {
        "fridge_longest_above_band_h": 0.0,
        "fridge_above_band_open_at_start": False,
        "fridge_above_band_open_at_end": False,
        "fridge_longest_not_served_h": 0.0,
        "fridge_not_served_open_at_start": False,
        "fridge_not_served_open_at_end": False,
        "fridge_temperature_nan_samples": 0,
        "fridge_temperature_estimated_samples": 0,
        "food_total_above_usda_h": 0.0,
        "food_longest_above_usda_h": 0.0,
        "food_safe_usda": True,
        "food_unsafe_since_usda": None,
        "food_usda_open_at_start": False,
        "food_usda_open_at_end": False,
        "food_total_without_power_h": 0.0,
        "food_longest_without_power_h": 0.0,
        "food_safe_cdc": True,
        "food_unsafe_since_cdc": None,
        "food_cdc_open_at_start": False,
        "food_cdc_open_at_end": False,
    }


def test_metrics_are_flat_and_json_serialisable_with_local_offsets():
    t0, t1 = _temps("c" + "w" * 13)
    n = t1.size
    m = food_safety_metrics(_times(n, "Europe/Berlin"), t0, t1, np.ones(n, bool),
                            np.zeros(n, bool), np.ones(n, bool), STEP)
    assert all(isinstance(v, float | int | bool | str | type(None)) for v in m.values())
    assert all(type(v) is not np.bool_ for v in m.values())
    assert json.loads(json.dumps(m)) == m
    # Warm from step 1 (00:10 local): fails at 02:20 local, CEST is UTC+2.
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:20:00+02:00"
    assert pd.Timestamp(m["food_unsafe_since_usda"]) == pd.Timestamp("2024-07-01T00:20Z")


def test_metrics_reject_naive_times_mismatched_lengths_and_bad_steps():
    t0, t1 = _temps("ccc")
    on = np.ones(3, bool)
    naive = pd.date_range("2024-07-01", periods=3, freq="10min")
    with pytest.raises(ValueError, match="timezone-aware"):
        food_safety_metrics(naive, t0, t1, on, on, on, STEP)
    with pytest.raises(ValueError, match="one length"):
        food_safety_metrics(_times(3), t0, t1, on[:2], on, on, STEP)
    with pytest.raises(ValueError, match="one length"):
        food_safety_metrics(_times(3), t0, t1, on, on, on[:2], STEP)
    with pytest.raises(ValueError, match="t_fr_next_est_c"):
        food_safety_metrics(_times(3), t0, t1, on, on, on, STEP, t_fr_next_est_c=t1[:2])
    with pytest.raises(ValueError, match="step_s"):
        food_safety_metrics(_times(3), t0, t1, on, on, on, 0)
    with pytest.raises(ValueError, match="usda_max_h"):
        FoodSafetyRules(usda_max_h=-1.0)
