"""The service's clock on a fake time source: steps on time, a late step at once, steps that
passed whole reported missed and never run, a resumed service after its last step, and
every step yielded or missed once, in order, whatever the time source does."""

from __future__ import annotations

import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from resilient_hems.service.clock import LiveClock, WallTime

START = pd.Timestamp("2017-09-11T00:00:00-04:00")
STEP_S = 600
STEP = pd.Timedelta(seconds=STEP_S)


def _t(i: float) -> pd.Timestamp:
    return START + i * STEP


class FakeTime:
    """A time source and a sleep on it: a sleep of ``x`` wall seconds moves the time by
    ``x * speed``, then by the next of ``jumps`` (a house restarted, a clock message) [s]."""

    def __init__(self, now: pd.Timestamp, speed: float = 1.0, jumps: tuple[float, ...] = ()):
        self.time, self.speed, self.jumps = now, speed, list(jumps)
        self.sleeps_s: list[float] = []

    def now(self) -> pd.Timestamp:
        return self.time

    def sleep(self, wall_s: float) -> None:
        self.sleeps_s.append(wall_s)
        jump_s = self.jumps.pop(0) if self.jumps else 0.0
        self.time += pd.Timedelta(seconds=wall_s * self.speed + jump_s)

    def advance(self, s: float) -> None:
        self.time += pd.Timedelta(seconds=s)


def _clock(fake: FakeTime, missed: list[pd.Timestamp] | None = None, **kw) -> LiveClock:
    return LiveClock(start=START, step_s=STEP_S, now=fake.now, sleep=fake.sleep,
                     speed=fake.speed, on_missed=None if missed is None else missed.extend,
                     **kw)


def test_steps_on_time_are_yielded_at_their_start():
    fake = FakeTime(_t(0) - pd.Timedelta(seconds=5), speed=60.0)
    missed: list[pd.Timestamp] = []
    seen = []
    for t in _clock(fake, missed, stop_after=4):
        assert fake.now() == t  # woke exactly at the step's start
        seen.append(t)
        fake.advance(30)  # the step's work
    assert seen == [_t(i) for i in range(4)] and missed == []
    assert max(fake.sleeps_s) <= 0.25  # waits in slices: a changed time source is seen


def test_a_wait_is_converted_to_wall_seconds_by_the_speed():
    fake = FakeTime(_t(0) - pd.Timedelta(seconds=60), speed=600.0)
    clock = _clock(fake, stop_after=1, slice_s=10.0)
    assert list(clock) == [_t(0)]
    assert fake.sleeps_s == [pytest.approx(0.1)]


def test_a_late_step_runs_at_once():
    fake = FakeTime(_t(0) + pd.Timedelta(seconds=STEP_S - 1))
    missed: list[pd.Timestamp] = []
    assert list(_clock(fake, missed, stop_after=1)) == [_t(0)]
    assert fake.sleeps_s == [] and missed == []


def test_a_service_down_for_three_and_a_half_steps_misses_three_and_runs_the_fourth():
    fake = FakeTime(_t(0))
    missed: list[pd.Timestamp] = []
    seen = []
    for t in _clock(fake, missed, stop_after=6):
        seen.append(t)
        if t == _t(0):  # down from step 1's start for 3.5 steps
            fake.time = _t(1) + 3.5 * STEP
            n_sleeps = len(fake.sleeps_s)
        if t == _t(4):
            assert len(fake.sleeps_s) == n_sleeps  # run at once, no wait
            assert missed == [_t(1), _t(2), _t(3)]
    assert seen == [_t(0), _t(4), _t(5)]
    assert missed == [_t(1), _t(2), _t(3)]


def test_missed_steps_are_reported_together_before_the_next_step():
    fake = FakeTime(_t(5) + pd.Timedelta(seconds=1))
    calls: list[list[pd.Timestamp]] = []
    clock = LiveClock(start=START, step_s=STEP_S, now=fake.now, sleep=fake.sleep,
                      stop_after=6, on_missed=calls.append)
    assert list(clock) == [_t(5)]
    assert calls == [[_t(i) for i in range(5)]]


def test_a_step_that_took_longer_than_a_step_makes_the_next_one_missed():
    fake = FakeTime(_t(0))
    missed: list[pd.Timestamp] = []
    seen = []
    for t in _clock(fake, missed, stop_after=4):
        seen.append(t)
        fake.advance(2.2 * STEP_S if t == _t(0) else 10)
    assert seen == [_t(0), _t(2), _t(3)] and missed == [_t(1)]


def test_a_resumed_clock_starts_after_the_logged_step():
    fake = FakeTime(_t(3))
    missed: list[pd.Timestamp] = []
    assert list(_clock(fake, missed, resume_after=_t(2), stop_after=4)) == [_t(3)]
    assert missed == []
    # a last step off the grid: the next step on it; one long past: missed since then
    fake = FakeTime(_t(5) + pd.Timedelta(seconds=10))
    missed = []
    clock = _clock(fake, missed, resume_after=_t(1) + pd.Timedelta(seconds=7), stop_after=6)
    assert list(clock) == [_t(5)]
    assert missed == [_t(2), _t(3), _t(4)]


def test_a_resume_before_the_start_starts_at_the_start():
    fake = FakeTime(_t(0))
    assert list(_clock(fake, resume_after=_t(-3), stop_after=2)) == [_t(0), _t(1)]


def test_stop_after_a_number_of_steps_or_a_time():
    assert len(list(_clock(FakeTime(_t(0)), stop_after=0))) == 0
    fake = FakeTime(_t(0))
    assert list(_clock(fake, stop_after=_t(2))) == [_t(0), _t(1)]
    fake = FakeTime(_t(0))
    assert list(_clock(fake, stop_after=_t(1.5))) == [_t(0), _t(1)]
    # steps missed at the end of the run are reported up to its end, not beyond
    fake, missed = FakeTime(_t(10)), []
    assert list(_clock(fake, missed, stop_after=3)) == []
    assert missed == [_t(0), _t(1), _t(2)]


def test_iterating_again_goes_on_never_back():
    fake = FakeTime(_t(0))
    clock = _clock(fake, stop_after=3)
    first = next(iter(clock))
    fake.advance(STEP_S)
    assert [first, *clock] == [_t(0), _t(1), _t(2)]
    assert list(clock) == []


def test_a_time_source_that_goes_back_only_makes_the_clock_wait():
    fake = FakeTime(_t(0), jumps=(-3 * STEP_S,))
    seen = []
    for t in _clock(fake, stop_after=3, slice_s=10.0):
        seen.append(t)
        fake.advance(1)
    assert seen == [_t(0), _t(1), _t(2)]


def test_a_clock_refuses_what_it_cannot_keep():
    fake = FakeTime(_t(0))
    with pytest.raises(ValueError, match="UTC offset"):
        LiveClock(start=START.tz_localize(None), step_s=STEP_S, now=fake.now)
    with pytest.raises(ValueError, match="step_s"):
        LiveClock(start=START, step_s=0, now=fake.now)
    with pytest.raises(ValueError, match="speed"):
        LiveClock(start=START, step_s=STEP_S, now=fake.now, speed=0.0)
    with pytest.raises(ValueError, match="stop_after"):
        LiveClock(start=START, step_s=STEP_S, now=fake.now, stop_after=-1)


def test_wall_time_runs_at_its_speed_from_its_start():
    wall = [100.0]
    clock = WallTime(START, speed=60.0, wall_s=lambda: wall[0])
    assert clock.now() == START
    wall[0] = 110.0
    assert clock.now() == START + pd.Timedelta(minutes=10)


@settings(max_examples=300, deadline=None)
@given(
    start_offset_s=st.integers(-2 * STEP_S, 5 * STEP_S),
    work_s=st.lists(st.integers(-3 * STEP_S, 4 * STEP_S), max_size=12),
    jumps_s=st.lists(st.integers(-3 * STEP_S, 4 * STEP_S), max_size=12),
    n=st.integers(0, 10),
    resume=st.one_of(st.none(), st.integers(-2, 6)),
    speed=st.sampled_from([1.0, 60.0, 600.0]),
)
def test_every_step_is_yielded_or_missed_once_in_order(start_offset_s, work_s, jumps_s, n,
                                                        resume, speed):
    """Whatever the time source does between steps (``work_s``: a step's work, or a house
    clock going back) and while the clock waits (``jumps_s``), the steps yielded (each in
    its own step) and those missed (each passed whole when reported) are disjoint, each in
    order, and together every step of the run after the resumed one."""
    fake = FakeTime(_t(0) + pd.Timedelta(seconds=start_offset_s), speed, tuple(jumps_s))
    missed: list[pd.Timestamp] = []

    def on_missed(times: list[pd.Timestamp]) -> None:
        assert times and all(t + STEP <= fake.now() for t in times)  # passed whole
        missed.extend(times)

    resume_after = None if resume is None else _t(resume)
    seen = []
    work = list(work_s)
    # slices of 100 s of house time at most: the jumps land inside waits
    clock = LiveClock(start=START, step_s=STEP_S, now=fake.now, sleep=fake.sleep, speed=speed,
                      stop_after=n, resume_after=resume_after, on_missed=on_missed,
                      slice_s=100.0 / speed)
    for t in clock:
        assert fake.now() >= t and fake.now() < t + STEP  # yielded in its own step
        seen.append(t)
        fake.advance(work.pop(0) if work else 0)
    first = 0 if resume is None else max(0, resume + 1)
    assert sorted(seen + missed) == [_t(i) for i in range(first, n)]
    assert not set(seen) & set(missed)
    assert seen == sorted(seen) and missed == sorted(missed)
    assert len(set(seen)) == len(seen)
