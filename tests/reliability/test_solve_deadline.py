"""The MPC's wall-clock guard around a solve: a solve that passes its deadline is abandoned
in that step (previous plan, then baseline), no second solve starts while it still runs,
the loop goes on, and nothing waits for it at exit."""

from __future__ import annotations

import multiprocessing
import multiprocessing.queues
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator

import numpy as np
import pandas as pd
import pytest

from resilient_hems.config import ControllerConfig, ScenarioConfig, parse_config
from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.mpc.controller import (
    DEFAULT_SOLVE_DEADLINE_S,
    DeadlineSolve,
    MPCController,
)
from resilient_hems.control.mpc.dp import WarmDP
from resilient_hems.control.mpc.problem import HorizonInputs, Plan, controller_model
from resilient_hems.control.supervisor import Supervisor
from resilient_hems.estimate import make_estimator
from resilient_hems.exogenous import build_exogenous
from resilient_hems.forecast.perfect import PerfectForecaster
from resilient_hems.messages import DecisionSource, Forecast, Observation, SolveStatus
from resilient_hems.metrics import run_metrics
from resilient_hems.sim.loop import run_loop
from resilient_hems.sim.plant import SimulatedPlant
from resilient_hems.sim.record import FrameSink

DAY = ScenarioConfig().updated(simulation={"days": 1.0})
MODEL = controller_model(DAY)
N = MODEL.n
DEADLINE = 0.2
SLACK = 0.3  # what a loaded 2-core test machine may add to a wake-up
NOW = pd.Timestamp("2017-09-11T00:00:00-05:00")


def idle_plan(inputs: HorizonInputs) -> Plan:
    """A plan that runs nothing: feasible for the model from any in-band state."""
    z = np.zeros(len(inputs.pv_wh))
    return Plan(z, z, z, np.full_like(z, inputs.t_fr0_c), np.full_like(z, inputs.e_bat0_wh),
                0.0)


class Scripted:
    """A fake solve: sleeps (or spins, holding the GIL between switches) ``delay_s`` on
    the calls listed, answers at once otherwise; records each call's thread."""

    def __init__(self, slow_calls: set[int], delay_s: float, spin: bool = False):
        self.slow_calls, self.delay_s, self.spin = slow_calls, delay_s, spin
        self.threads: list[int] = []
        self.finished = 0

    def __call__(self, inputs: HorizonInputs) -> Plan:
        self.threads.append(threading.get_ident())
        if len(self.threads) in self.slow_calls:
            end = time.perf_counter() + self.delay_s
            if self.spin:
                while time.perf_counter() < end:
                    pass
            else:
                time.sleep(self.delay_s)
        self.finished += 1
        return idle_plan(inputs)


def _mpc(solve, deadline: float | None = DEADLINE) -> MPCController:
    return MPCController(model=MODEL, solve=solve, fallback=BaselineController(MODEL),
                         solve_deadline_s=deadline)


def _inputs(k: int) -> tuple[Observation, Forecast]:
    obs = Observation(time=NOW + pd.Timedelta(minutes=10 * k), t_fr_c=2.0,
                      e_bat_wh=4000.0)
    fc = Forecast(np.zeros(N), np.full(N, 28.0), np.zeros(N))
    return obs, fc


def _wait_until_idle(guard: DeadlineSolve | None, limit_s: float = 10.0) -> None:
    assert guard is not None
    end = time.perf_counter() + limit_s
    while guard.busy:
        assert time.perf_counter() < end, "the abandoned solve never finished"
        time.sleep(0.01)


@pytest.mark.parametrize("spin", [False, True], ids=["sleeping", "spinning"])
def test_a_solve_past_its_deadline_falls_back_in_time_and_the_next_steps_work(spin):
    solve = Scripted(slow_calls={2}, delay_s=1.0, spin=spin)
    mpc = _mpc(solve)
    first = mpc.decide(*_inputs(0))
    assert first.source is DecisionSource.MPC

    t0 = time.perf_counter()
    late = mpc.decide(*_inputs(1))
    took = time.perf_counter() - t0
    assert DEADLINE <= took < DEADLINE + SLACK
    assert late.source is DecisionSource.PREVIOUS_PLAN  # the chain: previous plan first
    assert late.status is SolveStatus.TIME_LIMIT
    assert "deadline of 0.2 s passed" in late.status_detail
    assert late.solve_time_s == pytest.approx(took, abs=0.05)

    # while the abandoned solve runs, no second one starts and the step does not wait
    t0 = time.perf_counter()
    meanwhile = mpc.decide(*_inputs(2))
    assert time.perf_counter() - t0 < 0.1
    assert len(solve.threads) == 2 and solve.finished == 1
    assert meanwhile.source is DecisionSource.PREVIOUS_PLAN
    assert meanwhile.status is SolveStatus.TIME_LIMIT
    assert "still running" in meanwhile.status_detail

    _wait_until_idle(mpc.guard)
    again = mpc.decide(*_inputs(3))
    assert again.source is DecisionSource.MPC and len(solve.threads) == 3


def test_with_no_previous_plan_the_step_takes_the_baseline():
    mpc = _mpc(Scripted(slow_calls={1}, delay_s=0.6))
    d = mpc.decide(*_inputs(0))
    assert d.source is DecisionSource.FALLBACK and d.status is SolveStatus.TIME_LIMIT
    _wait_until_idle(mpc.guard)


def test_every_solve_runs_on_one_worker_thread():
    """HiGHS keeps a scheduler per calling thread and has deadlocked when run from
    short-lived threads, so the guard keeps one long-lived thread per controller."""
    solve = Scripted(slow_calls=set(), delay_s=0.0)
    mpc = _mpc(solve)
    for k in range(5):
        mpc.decide(*_inputs(k))
    assert len(set(solve.threads)) == 1 and solve.threads[0] != threading.get_ident()


def test_without_a_deadline_the_solve_runs_in_the_calling_thread():
    solve = Scripted(slow_calls=set(), delay_s=0.0)
    _mpc(solve, deadline=None).decide(*_inputs(0))
    assert solve.threads == [threading.get_ident()]


def test_an_exception_in_the_worker_is_the_step_s_error():
    def crash(_inputs: HorizonInputs) -> Plan:
        raise ValueError("bad horizon")

    d = _mpc(crash).decide(*_inputs(0))
    assert d.source is DecisionSource.FALLBACK
    assert d.status_text == "error: ValueError: bad horizon"


class paced:
    """The steps' start times with a pause after each, as a wall clock would wait for the
    next step (here 20 ms for 10 min), so an abandoned solve can finish within a few."""

    step_s = 600

    def __init__(self, times: pd.DatetimeIndex, pause_s: float):
        self.times, self.pause_s = times, pause_s

    def __iter__(self) -> Iterator[pd.Timestamp]:
        for t in self.times:
            yield t
            time.sleep(self.pause_s)


def test_a_closed_loop_rides_through_an_overrun():
    """A real DP whose 6th solve stalls 1.5 s against a 1-s deadline (which the DP's tens
    of ms never reach, even on a loaded machine): that step and the ones while it still
    runs fall back, the rest of the day is the MPC's, the run completes."""
    exo = build_exogenous(DAY)

    class StallOnce:
        def __init__(self):
            self.dp, self.calls = WarmDP(MODEL), 0

        def __call__(self, inputs: HorizonInputs) -> Plan:
            self.calls += 1
            if self.calls == 6:
                time.sleep(1.5)
            return self.dp(inputs)

    mpc = _mpc(StallOnce(), deadline=1.0)
    sup = Supervisor(inner=mpc, model=MODEL, horizon=N, steps_per_day=144,
                     limits=DAY.supervisor)
    sink = FrameSink()
    run_loop(SimulatedPlant.of(DAY, exo), PerfectForecaster(exo, N), make_estimator(DAY), sup,
             paced(exo.times[:exo.n_steps], 0.02), sink)
    ts = sink.frame()
    status = ts["solve_status"].tolist()
    assert status[:5] == ["optimal"] * 5 and status[5] == "time_limit"
    assert ts["source"].iloc[5] == "previous_plan"
    # the overrun step and those while it still ran: one block, then solves again
    end = next(k for k in range(5, len(status)) if status[k] != "time_limit")
    assert end >= 7
    assert run_metrics(ts, 600, 0.0, 4.0)["time_limit_steps"] == end - 5
    assert set(ts["source"].iloc[5:end]) <= {"previous_plan", "fallback"}
    # (the first solve after it may find the fridge below the band, where the baseline's
    # thermostat left it, and report it infeasible; the MPC takes over again from there)
    assert (ts["source"].iloc[end + 5:] == "mpc").all()


@pytest.mark.parametrize("spin", [False, True], ids=["sleeping", "spinning"])
def test_nothing_waits_for_an_abandoned_solve_at_exit(spin):
    script = textwrap.dedent(f"""
        import time
        import numpy as np
        import pandas as pd
        from resilient_hems.config import ScenarioConfig
        from resilient_hems.control.baseline import BaselineController
        from resilient_hems.control.mpc.controller import MPCController
        from resilient_hems.control.mpc.problem import controller_model
        from resilient_hems.messages import Forecast, Observation

        def stuck(inputs):
            end = time.perf_counter() + 120
            while time.perf_counter() < end:
                {"pass" if spin else "time.sleep(0.5)"}

        model = controller_model(ScenarioConfig())
        mpc = MPCController(model=model, solve=stuck, fallback=BaselineController(model),
                            solve_deadline_s={DEADLINE})
        n = model.n
        fc = Forecast(np.zeros(n), np.full(n, 28.0), np.zeros(n))
        now = pd.Timestamp("2017-09-11T00:00:00-05:00")
        d = mpc.decide(Observation(time=now, t_fr_c=2.0, e_bat_wh=4000.0), fc)
        print(d.source.value, d.status.value)
    """)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["fallback", "time_limit"]
    assert time.perf_counter() - t0 < 30  # the solve would run 120 s


def _decide_in_child(mpc: MPCController, out: multiprocessing.queues.Queue) -> None:
    d = mpc.decide(*_inputs(1))
    out.put((d.source.value, d.status.value))


@pytest.mark.skipif(sys.platform != "linux", reason="fork")
def test_a_forked_child_gets_its_own_worker():
    """Fork copies only the forking thread: a guard carried into the child must not wait
    on the parent's worker (every solve would pass its deadline)."""
    mpc = _mpc(Scripted(slow_calls=set(), delay_s=0.0), deadline=5.0)
    assert mpc.decide(*_inputs(0)).source is DecisionSource.MPC
    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    child = ctx.Process(target=_decide_in_child, args=(mpc, out))
    t0 = time.perf_counter()
    child.start()
    child.join(30)
    assert child.exitcode == 0
    assert out.get(timeout=5) == ("mpc", "optimal")
    assert time.perf_counter() - t0 < 4.0  # well inside the 5-s deadline


def test_the_deadline_is_configured_and_above_the_solver_s_own_limit():
    c = ControllerConfig()
    assert c.solve_deadline_s > c.time_limit_s
    assert c.solve_deadline_s == DEFAULT_SOLVE_DEADLINE_S
    built = MPCController(model=MODEL, solve=idle_plan, fallback=BaselineController(MODEL))
    assert built.solve_deadline_s == 6.0
    cfg = parse_config({"controller": {"solve_deadline_s": 0.5}})
    assert cfg.controller.solve_deadline_s == 0.5
    with pytest.raises(ValueError, match="solve_deadline_s"):
        parse_config({"controller": {"solve_deadline_s": 0.0}})
