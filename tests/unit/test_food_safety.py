"""Food-safety spells and verdicts against hand-made series and hand-computed times.

All series use 10-min steps starting 2024-07-01 00:00 UTC, so the end of step k is
00:00 + (k + 1) x 10 min. Warm samples are 6.0 °C (above 4.0 and 4.4), cool ones 3.0 °C.
"""

import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

from resilient_hems.food_safety import (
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


def _times(n: int, tz: str = "UTC") -> pd.DatetimeIndex:
    return pd.date_range("2024-07-01 00:00", periods=n, freq="10min", tz=tz)


def _temps(pattern: str, initial: float = COOL) -> tuple[np.ndarray, np.ndarray]:
    """'c'/'w'/'n' per step-end sample (cool, warm, NaN); returns (t_fr_c, t_fr_next_c)."""
    values = {"c": COOL, "w": WARM, "n": math.nan}
    t_next = np.array([values[ch] for ch in pattern], dtype=float)
    t_start = np.concatenate(([initial], t_next[:-1])) if t_next.size else np.array([])
    return t_start, t_next


def _temp_metrics(pattern: str, initial: float = COOL) -> dict:
    t0, t1 = _temps(pattern, initial)
    n = t1.size
    # The fridge always powered: only the temperature rule can fail.
    return food_safety_metrics(_times(n), t0, t1, np.ones(n, bool), np.ones(n, bool), STEP)


def _power_metrics(needed: np.ndarray, powered: np.ndarray) -> dict:
    n = needed.size
    t = np.full(n, COOL)
    return food_safety_metrics(_times(n), t, t, needed, powered, STEP)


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


def test_longest_not_served_needs_both_need_and_no_power():
    needed = np.array([1, 1, 1, 0, 1, 1], bool)
    powered = np.array([0, 0, 1, 0, 0, 0], bool)
    # Not served: steps 0, 1 and 4, 5; step 3 is unpowered but not needed.
    assert longest_not_served_h(needed, powered, STEP) == pytest.approx(20 / 60)


# --- USDA rule -------------------------------------------------------------------------


def test_usda_exactly_two_hours_is_safe():
    m = _temp_metrics("cc" + "w" * 12 + "cc")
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


def test_usda_reports_the_first_failing_spell():
    # Spells at steps 1-13 (from 00:10) and 15-27: both fail, the first one is reported.
    v = usda_verdict(*_temps("c" + "w" * 13 + "c" + "w" * 13), STEP)
    assert v.fail_step == 13  # end of step 13 = 02:20 = 00:10 + 2 h 10 min


def test_usda_two_ninety_minute_spells_split_by_one_cool_step_are_safe():
    m = _temp_metrics("w" * 9 + "c" + "w" * 9)
    assert m["food_longest_above_usda_h"] == 1.5
    assert m["food_safe_usda"] is True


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


def test_usda_spell_open_at_the_start_of_the_run_counts_from_the_run_start():
    # Warm before the run: the spell is counted from 00:00, failing at 02:10 (upper bound).
    m = _temp_metrics("w" * 13 + "c", initial=WARM)
    assert m["food_safe_usda"] is False
    assert m["food_unsafe_since_usda"] == "2024-07-01T02:10:00+00:00"
    assert m["food_usda_open_at_start"] is True
    assert m["fridge_above_band_open_at_start"] is True
    assert m["food_usda_open_at_end"] is False


def test_warm_before_the_run_but_cooled_in_the_first_step_is_flagged_not_counted():
    m = _temp_metrics("cccc", initial=WARM)
    assert m["food_usda_open_at_start"] is True
    assert m["food_longest_above_usda_h"] == 0.0
    assert m["food_safe_usda"] is True


def test_usda_threshold_is_above_four_point_four_not_the_band_top():
    # 4.2 °C is above the band (4.0) but not above 4.4: 3 h of it is USDA-safe.
    t = np.full(18, 4.2)
    m = food_safety_metrics(_times(18), t, t, np.ones(18, bool), np.ones(18, bool), STEP)
    assert m["fridge_longest_above_band_h"] == 3.0
    assert m["food_longest_above_usda_h"] == 0.0
    assert m["food_safe_usda"] is True


def test_usda_nan_is_not_above_and_splits_a_spell():
    # 13 warm-or-unknown samples with a NaN in the middle: two 1 h spells, safe.
    m = _temp_metrics("c" + "w" * 6 + "n" + "w" * 6 + "c")
    assert m["fridge_temperature_nan_samples"] == 1
    assert m["food_longest_above_usda_h"] == 1.0
    assert m["food_safe_usda"] is True
    # An unknown initial temperature does not open a spell at the start.
    m = _temp_metrics("wcc", initial=math.nan)
    assert m["food_usda_open_at_start"] is False
    assert m["fridge_above_band_open_at_start"] is False


def test_durations_are_compared_exactly_not_by_adding_float_hours():
    # 0.1 h steps: 0.1 + 0.1 + 0.1 > 0.3 in floats, yet 3 steps are exactly 0.3 h.
    rules = FoodSafetyRules(usda_max_h=0.3, cdc_max_no_power_h=0.3)
    assert usda_verdict(*_temps("www"), 360, rules).safe is True
    assert usda_verdict(*_temps("wwww"), 360, rules).fail_step == 3
    on = np.ones(3, bool)
    assert cdc_verdict(on, ~on, 360, rules).fail_step == 2
    assert cdc_verdict(on[:2], ~on[:2], 360, rules).safe is True


# --- CDC rule --------------------------------------------------------------------------


def test_cdc_exactly_four_hours_without_power_fails_when_it_reaches_four_hours():
    # Not served from step 2 (00:20) for 24 steps: 4 h is reached at 04:20.
    needed = np.ones(30, bool)
    powered = np.ones(30, bool)
    powered[2:26] = False
    m = _power_metrics(needed, powered)
    assert m["fridge_longest_not_served_h"] == 4.0
    assert m["food_safe_cdc"] is False
    assert m["food_unsafe_since_cdc"] == "2024-07-01T04:20:00+00:00"
    assert m["fridge_not_served_open_at_start"] is False
    assert m["fridge_not_served_open_at_end"] is False


def test_cdc_three_hours_fifty_without_power_is_safe():
    needed = np.ones(30, bool)
    powered = np.ones(30, bool)
    powered[2:25] = False
    m = _power_metrics(needed, powered)
    assert m["fridge_longest_not_served_h"] == pytest.approx(230 / 60)
    assert m["food_safe_cdc"] is True
    assert m["food_unsafe_since_cdc"] is None


def test_cdc_a_step_without_need_breaks_the_spell():
    needed = np.ones(30, bool)
    needed[14] = False  # the fridge was cold enough: not a not-served step
    m = _power_metrics(needed, np.zeros(30, bool))
    assert m["fridge_longest_not_served_h"] == pytest.approx(150 / 60)
    assert m["food_safe_cdc"] is True
    assert m["fridge_not_served_open_at_start"] is True
    assert m["fridge_not_served_open_at_end"] is True


# --- entry point -----------------------------------------------------------------------


def test_empty_run():
    empty = np.array([])
    m = food_safety_metrics(_times(0), empty, empty, empty.astype(bool),
                            empty.astype(bool), STEP)
    assert m == {
        "fridge_longest_above_band_h": 0.0,
        "fridge_above_band_open_at_start": False,
        "fridge_above_band_open_at_end": False,
        "fridge_longest_not_served_h": 0.0,
        "fridge_not_served_open_at_start": False,
        "fridge_not_served_open_at_end": False,
        "fridge_temperature_nan_samples": 0,
        "food_longest_above_usda_h": 0.0,
        "food_safe_usda": True,
        "food_unsafe_since_usda": None,
        "food_usda_open_at_start": False,
        "food_usda_open_at_end": False,
        "food_safe_cdc": True,
        "food_unsafe_since_cdc": None,
    }


def test_metrics_are_flat_and_json_serialisable_with_local_offsets():
    t0, t1 = _temps("c" + "w" * 13)
    n = t1.size
    m = food_safety_metrics(_times(n, "Europe/Berlin"), t0, t1, np.ones(n, bool),
                            np.zeros(n, bool), STEP)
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
        food_safety_metrics(naive, t0, t1, on, on, STEP)
    with pytest.raises(ValueError, match="one length"):
        food_safety_metrics(_times(3), t0, t1, on[:2], on, STEP)
    with pytest.raises(ValueError, match="step_s"):
        food_safety_metrics(_times(3), t0, t1, on, on, 0)
    with pytest.raises(ValueError, match="usda_max_h"):
        FoodSafetyRules(usda_max_h=-1.0)
