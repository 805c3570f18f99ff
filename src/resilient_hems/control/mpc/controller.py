"""Receding-horizon MPC: solve the horizon problem, gate on the solve status, apply the
first step (paper section III-B.1), fall back to the baseline rule when no usable plan
exists.

A plan is used when it is optimal within the gap, or when the time limit stopped the
solver with an incumbent that passes an independent check against the controller model
(hard limits respected when the decisions are replayed). Otherwise the step takes the
baseline's command and the fallback is counted in the decision's ``source``.

Every solve runs under a wall-clock deadline (``solve_deadline_s``, from
``[controller] solve_deadline_s``), whatever the solver does with its own time limit: a
solve that has not returned by then is abandoned for that step, which falls back along the
same chain with status ``time_limit`` and a detail saying the deadline passed. See
:class:`DeadlineSolve` for how, and for what an abandoned solve still costs.

What the horizon's problem calls the PV of a step (``HorizonInputs.pv_wh``, the energy at
the battery's bus before the loads) is here the step's *net available energy*: the PV
forecast, plus the grid the forecast expects in the step (``Forecast.grid_wh``: a storm
watch's steps before the outage), minus the always-on load's DC share (``always_on_wh /
eta_inverter``: the plant serves it first, so the plan must never count on its energy).
The grid is a supply like the PV at the bus (``sim.plant``), so the model needs nothing
else: a surplus charges the battery at the chosen rate, a deficit draws on it. At night
with an always-on load the net is below zero with every load off, a deficit the battery
carries like any other (the DP's actions, ``dp.grid.action_table``, and the model's
replay take a negative net as a draw; the MILP fixes its PV column to it). A plan is
checked against the same net energy it was made for.
"""

from __future__ import annotations

import queue
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from resilient_hems.config import ControllerConfig
from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.mpc.problem import ControllerModel, HorizonInputs, Plan, simulate_model
from resilient_hems.messages import (
    Command,
    Decision,
    DecisionSource,
    Forecast,
    Observation,
    SolveStatus,
)

Solve = Callable[[HorizonInputs], Plan]


def gamma_to_command(u_fr: float, u_s: float, gamma: float, fast_factor: float) -> Command:
    """Map the first step of a plan to the plant (paper section III-B.1): c, d and x_bat."""
    return Command(
        u_fr=int(u_fr > 0.5),
        u_s=int(u_s > 0.5),
        charge=int(gamma > 0),
        discharge=int(gamma < 0),
        rate=fast_factor if gamma > 1.0 else 1.0,
    )


def plan_is_usable(model: ControllerModel, inp: HorizonInputs, plan: Plan) -> bool:
    """Replay the plan's first decision (the one applied) through the controller model and
    check the hard limits."""
    if not plan.status.has_plan or not np.all(np.isfinite(plan.u_fr)):
        return False
    *_, ok = simulate_model(model, inp, plan.u_fr[:1], plan.u_s[:1], plan.gamma[:1] > 1.0)
    return bool(ok[0])


def failed_plan(n: int, status: SolveStatus, detail: str = "") -> Plan:
    """A plan that carries no decisions, only why there are none."""
    nan = np.full(n, np.nan)
    return Plan(nan, nan, nan, nan, nan, float("nan"), status=status, gap=float("inf"),
                status_detail=detail)


DEFAULT_SOLVE_DEADLINE_S: float = ControllerConfig.model_fields["solve_deadline_s"].default
"""The configuration's default deadline, for an MPC built without one."""


@dataclass(eq=False)
class _Job:
    """One solve handed to the worker; ``done`` is set when it returned or raised."""

    solve: Solve
    inputs: HorizonInputs
    done: threading.Event = field(default_factory=threading.Event)
    plan: Plan | None = None
    error: BaseException | None = None


def _work(jobs: queue.SimpleQueue[_Job | None]) -> None:
    """The worker thread: solve jobs in turn until the ``None`` that ends it. It holds no
    reference to its :class:`DeadlineSolve`, so dropping that ends the thread."""
    while (job := jobs.get()) is not None:
        try:
            job.plan = job.solve(job.inputs)
        except BaseException as err:  # handed to the caller, who decides what it means
            job.error = err
        finally:
            job.done.set()
            del job  # an abandoned job's plan and inputs need not outlive it


class DeadlineSolve:
    """``solve`` with a wall-clock deadline: each call runs it in a worker thread and waits
    at most ``deadline_s``; past that it returns a plan without decisions (status
    ``time_limit``, detail "deadline ... passed") and leaves the solve to finish on its own.

    Why a thread: a solve's state (the DP's warm start, the MILP's HiGHS model, the fault
    injection's random stream) lives in the solve object and is not picklable in general,
    and a worker process would also have to ship each horizon and plan across; a thread
    shares them and costs a queue hand-off and a wake-up per solve (about 38 000
    instructions, 15 us on an idle core and 50 us median on a loaded 2-core machine, against
    a DP solve of a few to 25 ms). Why one long-lived thread rather than one per solve:
    HiGHS sets up its task scheduler per calling thread and has been seen to deadlock when
    run from short-lived threads (ERGO-Code/HiGHS#1886), and one thread keeps every solve
    of a run on the same thread.

    What a thread cannot do is stop a solve: Python cannot kill a thread, so an abandoned
    solve runs until it returns, on its own CPU time. Therefore no new solve is started
    while it runs (the solve objects are not safe to enter twice, and a second stuck solve
    would only pile up; with one worker two solves never overlap, but a queued one would
    wait behind it): those steps fall back at once with a detail saying so, and the first
    step after it has returned solves again; its late plan is dropped (it was for an older
    state). The thread is a daemon, so a solve that never returns does not keep the
    interpreter from exiting. The deadline is only as prompt as the solver lets the
    waiting thread run: numpy and HiGHS release the GIL for much of their work and pure
    Python yields it every 5 ms (``sys.getswitchinterval``), but a C call that holds the
    GIL delays the fallback until it returns.
    """

    def __init__(self, solve: Solve, deadline_s: float):
        self.solve, self.deadline_s = solve, deadline_s
        self._jobs: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._abandoned: _Job | None = None
        self._abandoned_at = 0.0

    def __call__(self, inputs: HorizonInputs) -> Plan:
        n = len(inputs.pv_wh)
        self._start()
        if self._abandoned is not None:
            if not self._abandoned.done.is_set():
                age = time.perf_counter() - self._abandoned_at
                return failed_plan(
                    n, SolveStatus.TIME_LIMIT,
                    f"the solve abandoned at its {self.deadline_s:g}-s deadline is still "
                    f"running ({age:.1f} s since it started); no new solve started",
                )
            self._abandoned = None
        job = _Job(self.solve, inputs)
        t0 = time.perf_counter()
        self._jobs.put(job)
        try:
            finished = job.done.wait(self.deadline_s)
        except BaseException:  # interrupted while waiting (Ctrl-C): the solve runs on
            self._abandoned, self._abandoned_at = job, t0
            raise
        if not finished:
            self._abandoned, self._abandoned_at = job, t0
            plan = failed_plan(n, SolveStatus.TIME_LIMIT,
                               f"deadline of {self.deadline_s:g} s passed; solve abandoned")
            plan.solve_time_s = time.perf_counter() - t0
            return plan
        if job.error is not None:
            raise job.error
        assert job.plan is not None
        return job.plan

    @property
    def busy(self) -> bool:
        """Whether an abandoned solve is still running."""
        return self._abandoned is not None and not self._abandoned.done.is_set()

    def _start(self) -> None:
        """A worker, unless one is alive: on the first call, and in a child forked from a
        process that had one (only the forking thread is copied, and so is a queue that
        nothing would ever read, or an abandoned job that would never finish)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._jobs, self._abandoned = queue.SimpleQueue(), None
        self._thread = threading.Thread(target=_work, args=(self._jobs,), daemon=True,
                                        name="mpc-solve")
        self._thread.start()
        # when this guard goes, its thread ends after the job it may still be running
        weakref.finalize(self, self._jobs.put, None)


@dataclass
class MPCController:
    """MPC with a solver callback (MILP or DP) and a fixed fallback chain:
    fresh plan -> the previous plan shifted by the steps since it was made (while it is
    younger than ``max_plan_age_steps`` and its next step is feasible from the measured
    state) -> the baseline rule. Every decision records which of them it came from.

    ``solve`` runs under :class:`DeadlineSolve` with ``solve_deadline_s`` (None: unguarded,
    in the calling thread)."""

    model: ControllerModel
    solve: Solve
    fallback: BaselineController
    fast_factor: float = 2.0
    max_plan_age_steps: int = 6
    name: str = "mpc"
    last_plan: Plan | None = None
    plan_age: int = 0
    solve_deadline_s: float | None = DEFAULT_SOLVE_DEADLINE_S
    always_on_wh: float = 0.0  # the always-on AC load a step, reserved [Wh]
    _guarded: DeadlineSolve | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.solve_deadline_s is not None:
            self._guarded = DeadlineSolve(self.solve, self.solve_deadline_s)

    @property
    def guard(self) -> DeadlineSolve | None:
        """The deadline guard around ``solve`` (None: unguarded)."""
        return self._guarded

    def decide(self, obs: Observation, forecast: Forecast) -> Decision:
        n = self.model.n
        if len(forecast) < n:
            raise ValueError(f"forecast has {len(forecast)} steps; the horizon needs {n}")
        inp = HorizonInputs(
            t_fr0_c=obs.t_fr_c,
            e_bat0_wh=obs.e_bat_wh,
            pv_wh=self.net_available_wh(forecast),
            t_house_c=forecast.t_house_c[:n],
            secondary_wh=forecast.secondary_wh[:n],
        )
        try:
            plan = (self.solve if self._guarded is None else self._guarded)(inp)
        except Exception as err:  # a crashing solver must not leave the house uncontrolled
            plan = failed_plan(n, SolveStatus.ERROR, f"{type(err).__name__}: {err}")
        # the fallback's thermostat follows the fridge either way, so a switch is seamless
        fallback = self.fallback.decide(obs, forecast)
        common = {"solve_time_s": plan.solve_time_s, "status": plan.status, "gap": plan.gap,
                  "status_detail": plan.status_detail}
        if plan_is_usable(self.model, inp, plan):
            self.last_plan, self.plan_age = plan, 0
            first = (plan.u_fr[0], plan.u_s[0], plan.gamma[0])
            return Decision(
                command=gamma_to_command(*first, self.fast_factor),
                source=DecisionSource.MPC,
                objective=plan.objective,
                **common,
            )
        self.plan_age += 1
        shifted = self._shifted_previous(inp)
        if shifted is not None:
            return Decision(command=shifted, source=DecisionSource.PREVIOUS_PLAN, **common)
        return Decision(command=fallback.command, source=DecisionSource.FALLBACK, **common)

    def net_available_wh(self, forecast: Forecast) -> np.ndarray:
        """The horizon's net available energy per step (module docstring) [Wh]: the PV
        forecast itself when there is no grid and no always-on load (the paper's case)."""
        n = self.model.n
        net = forecast.pv_wh[:n]
        if forecast.grid_wh is not None:
            net = net + forecast.grid_wh[:n]
        if self.always_on_wh:
            net = net - self.always_on_wh / self.model.eta_inverter
        return net

    def _shifted_previous(self, inp: HorizonInputs) -> Command | None:
        plan, age = self.last_plan, self.plan_age
        if plan is None or age >= min(self.max_plan_age_steps, self.model.n):
            return None
        u_fr, u_s, gamma = plan.u_fr[age:], plan.u_s[age:], plan.gamma[age:]
        # u_s may only be on where there is demand now
        u_s = u_s * (inp.secondary_wh[: len(u_s)] > 0)
        *_, ok = simulate_model(self.model, inp, u_fr[:1], u_s[:1], gamma[:1] > 1.0)
        if not ok[0]:
            return None
        return gamma_to_command(u_fr[0], u_s[0], gamma[0], self.fast_factor)
