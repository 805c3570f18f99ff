"""The DP's kernels in C (``dp/_ckernels.c``, built with the package) against numba's JIT of
the same kernels (``dp/kernels.py``): every entry point's outputs bit for bit on the calls
the passes make (random problems, both value types, a warm-started day), a process that
never imports numba, the GIL released during a call, calls of other argument types served
by the JIT, and a missing C module falling back to the JIT with a warning that says why
(``HEMS_KERNELS=aot``: an error in one line)."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import os
import subprocess
import sys
import threading
from collections import Counter
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_dp import _problems
from test_dp_kernels import _assert_same

from resilient_hems import native
from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.dp import DPGrid, WarmDP, passes, refine_plan, solve_dp
from resilient_hems.control.mpc.dp.grid import model_params
from resilient_hems.control.mpc.dp.passes import KERNEL_SPEC
from resilient_hems.control.mpc.problem import HorizonInputs, controller_model
from resilient_hems.exogenous import build_exogenous

MODEL = controller_model(ScenarioConfig())
ENTRY_POINTS = ("reachable_rows", "backward_2d", "forward_2d", "backward_1d", "forward_1d",
                "rollout")
VALUES_ARG = {"backward_2d": 19, "forward_2d": 9}
"""Where the entry points of either value type take their values."""
BLOCK_C = ("import sys\n"
           "sys.modules['resilient_hems.control.mpc.dp._ckernels'] = None  # as if not built\n")


def _c() -> native.Kernels:
    chosen = native.kernels(KERNEL_SPEC)
    assert chosen.kind == "aot", chosen.detail
    return chosen


def _jit() -> native.Kernels:
    return native._jit_kernels(KERNEL_SPEC, "test")


@contextlib.contextmanager
def kernels(chosen: Any) -> Iterator[Any]:
    """The passes run on ``chosen`` inside the block."""
    saved = passes.compiled()
    passes._KERNELS = chosen
    try:
        yield chosen
    finally:
        passes._KERNELS = saved


def _copy(x: Any) -> Any:
    return x.copy() if isinstance(x, np.ndarray) else x


def _same_bits(a: Any, b: Any, what: str) -> None:
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, what
        assert a.tobytes() == b.tobytes(), what
    else:
        assert type(a) is type(b) and a == b, what


class Tee:
    """Kernels that run each call on the C module and on the JIT, each on its own copy of
    the arguments, and check that both return the same result and leave every array
    argument with the same bytes (outputs and scratch included); the pass goes on with
    the C module's results. ``calls`` counts (entry point, value type)."""

    def __init__(self) -> None:
        self.c, self.jit = _c(), _jit()
        self.calls: Counter[tuple[str, str]] = Counter()

    def __getattr__(self, name: str) -> Any:
        c_fn, jit_fn = getattr(self.c, name).fn, getattr(self.jit, name)

        def call(*args: Any) -> Any:
            mine, theirs = list(map(_copy, args)), list(map(_copy, args))
            got = c_fn(*mine)
            assert got is not NotImplemented, f"{name}: the C module refused the passes' call"
            _same_bits(got, jit_fn(*theirs), f"{name}: result")
            for i, (a, b) in enumerate(zip(mine, theirs, strict=True)):
                _same_bits(a, b, f"{name}: argument {i}")
                if isinstance(a, np.ndarray):
                    args[i][...] = a
            vals = VALUES_ARG.get(name)
            self.calls[name, "float64" if vals is None else str(args[vals].dtype)] += 1
            return got

        return call


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems(), st.sampled_from(["float32", "float64"]))
def test_c_kernels_compute_the_jits_numbers_bit_for_bit(problem, dtype) -> None:
    """Random horizons and models (both value types): every call's outputs equal; so are
    plans, J and pass counts through the dispatch."""
    model, inputs = problem
    grid = DPGrid(dtype=dtype)  # type: ignore[arg-type]
    with kernels(Tee()):
        a = solve_dp(model, inputs, grid)
    with kernels(_c()) as c:
        b = solve_dp(model, inputs, grid)
    _assert_same(a, b)
    assert all(e["jit_calls"] == 0 for e in c.report()["entry_points"].values())


def test_every_entry_point_and_value_type_is_compared() -> None:
    exo = build_exogenous(ScenarioConfig().updated(simulation={"days": 2.0}))
    n = MODEL.n
    inputs = HorizonInputs(1.55, 2097.4, exo.pv_wh[:n], exo.t_house_c[:n],
                           exo.secondary_wh[:n])
    tee = Tee()
    with kernels(tee):
        for dtype in ("float32", "float64"):
            plan = solve_dp(MODEL, inputs, DPGrid(dtype=dtype))  # type: ignore[arg-type]
            refine_plan(MODEL, inputs, plan)
    seen = {name for name, _ in tee.calls}
    assert seen == set(ENTRY_POINTS), tee.calls
    for name in ("backward_2d", "forward_2d"):
        assert tee.calls[name, "float32"] and tee.calls[name, "float64"], tee.calls


def test_a_warm_day_of_the_irma_week_is_the_same_with_either_kernels() -> None:
    exo = build_exogenous(ScenarioConfig().updated(simulation={"days": 2.0}))
    n = MODEL.n

    def day(chosen: Any) -> list:
        with kernels(chosen):
            warm, plans, t, e = WarmDP(MODEL), [], 1.55, 2097.4
            for k in range(0, 144, 4):
                plan = warm(HorizonInputs(t, e, exo.pv_wh[k:k + n], exo.t_house_c[k:k + n],
                                          exo.secondary_wh[k:k + n]))
                plans.append(plan)
                t, e = float(plan.t_fr_c[3]), float(plan.e_bat_wh[3])
            return plans

    for a, b, c in zip(day(Tee()), day(_c()), day(_jit()), strict=True):
        _assert_same(a, c)
        _assert_same(b, c)


def test_an_mpc_process_never_imports_numba() -> None:
    """The point of the C module: a closed loop on the compiled passes without numba or
    llvmlite in the process."""
    code = (
        "import sys\n"
        "from resilient_hems.config import ScenarioConfig\n"
        "from resilient_hems.control.mpc.dp.passes import compiled\n"
        "from resilient_hems.studies.scenario import resolve_scenario, run_scenario\n"
        "cfg = ScenarioConfig().updated(simulation={'days': 0.25})\n"
        "r = run_scenario(resolve_scenario(cfg, 'mpc'))\n"
        "assert r.metrics['steps'] == 36, r.metrics['steps']\n"
        "k = compiled().report()\n"
        "print(k['kind'], sum(e['jit_calls'] for e in k['entry_points'].values()),\n"
        "      'numba' in sys.modules, 'llvmlite' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["aot", "0", "False", "False"], out.stderr


def _rollout_args(n: int, stride: int = 1) -> tuple:
    rng = np.random.default_rng(3)
    bits = (rng.random(n * stride) < 0.5).astype(np.float64)[::stride]
    flows = rng.uniform(0.0, 200.0, n * stride)[::stride]
    return (1.5, 2000.0, bits, bits[::-1].copy(), np.zeros(n, dtype=np.bool_), flows,
            np.full(n, 28.0), flows[::-1].copy(), model_params(MODEL),
            np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.bool_))


def _read_only(x: np.ndarray) -> np.ndarray:
    x = x.copy()
    x.flags.writeable = False
    return x


@pytest.mark.parametrize(("why", "change", "jit_error"), [
    ("a strided input", lambda a: a, None),
    ("float32 where float64", lambda a: (*a[:5], a[5].astype(np.float32), *a[6:]), None),
    ("a byte-swapped input", lambda a: (*a[:6], a[6].astype(">f8"), *a[7:]),
     "Unsupported array dtype"),
    ("a 2-D input", lambda a: (*a[:6], a[6][None, :], *a[7:]), "Cannot unify|array"),
    ("a read-only output", lambda a: (*a[:9], _read_only(a[9]), *a[10:]), "read"),
    ("an int for a float scalar", lambda a: (1, *a[1:]), None),
])
def test_a_call_the_c_module_does_not_take_goes_to_the_jit(why, change, jit_error) -> None:
    """The C function returns NotImplemented and the dispatch runs the JIT instead (the
    JIT's numbers, or its own error)."""
    strided = _rollout_args(50, stride=2)
    plain = tuple(np.array(a) if isinstance(a, np.ndarray) else a for a in strided)
    args = change(strided if why == "a strided input" else plain)
    c = _c()
    entry = c.calls["rollout"]
    assert entry.fn(*args) is NotImplemented, why  # type: ignore[attr-defined]
    before = entry.misses  # type: ignore[attr-defined]
    if jit_error:  # numba does not take it either
        with pytest.raises(Exception, match=jit_error):
            c.rollout(*args)
    else:
        c.rollout(*args)
        ref = tuple(map(_copy, args))
        _jit().rollout(*ref)
        for got, want in zip(args[9:], ref[9:], strict=True):
            np.testing.assert_array_equal(got, want)
    assert entry.misses == before + 1  # type: ignore[attr-defined]


def test_a_call_with_the_wrong_number_of_arguments_is_an_error() -> None:
    with pytest.raises(TypeError, match="rollout takes 13 arguments"):
        _c().calls["rollout"].fn(1.0)  # type: ignore[attr-defined]


def _counted_during(call) -> int:
    """How often the main thread counted while ``call`` ran in another thread: 0 when the
    call holds the GIL throughout (the switch interval is raised to 0.5 s, so that a call
    of a few ms that holds the GIL is never preempted for the counting thread)."""
    count, marks, done = [0], [], threading.Event()

    def work() -> None:
        marks.append(count[0])
        call()
        marks.append(count[0])
        done.set()

    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.5)
    try:
        thread = threading.Thread(target=work)
        thread.start()
        while not done.is_set():
            count[0] += 1
        thread.join()
    finally:
        sys.setswitchinterval(interval)
    return marks[1] - marks[0]


def test_a_c_kernel_releases_the_gil_while_it_runs() -> None:
    """As the JIT's nogil entry points do, so the deadline watcher runs during a pass.
    The control, a kernel compiled without nogil, shows the count can be 0."""
    from numba import njit

    @njit
    def spin(x):  # pragma: no cover - compiled
        acc = 0.0
        for i in range(x.shape[0]):
            acc += x[i] * 1.0000001
        return acc

    ones = np.ones(3_000_000)
    spin(ones[:3])
    assert _counted_during(lambda: spin(ones)) == 0
    args = _rollout_args(400_000)
    assert _counted_during(lambda: _c().rollout(*args)) > 0


def _run_with_env(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    env = {**{k: v for k, v in os.environ.items() if k != "HEMS_KERNELS"}, **env}
    return subprocess.run([sys.executable, "-W", "always", "-c", code], env=env,
                          capture_output=True, text=True)


def test_without_the_c_module_the_jit_runs_and_a_warning_says_why() -> None:
    code = BLOCK_C + ("from resilient_hems.control.mpc.dp.passes import compiled\n"
                      "print(compiled().kind)\n")
    out = _run_with_env(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["jit"]
    assert "the DP kernels cannot run compiled ahead of time: its C extension is not built " \
           "(pip install -e ." in out.stderr
    assert "using numba's JIT kernels" in out.stderr
    strict = _run_with_env(code, HEMS_KERNELS="aot")
    assert strict.returncode != 0 and "KernelBuildError" in strict.stderr
    assert "HEMS_KERNELS=aot rules out numba's JIT" in strict.stderr


def test_the_jit_chosen_outright_runs_without_a_warning() -> None:
    jit_code = (
        "from resilient_hems.config import ScenarioConfig\n"
        "from resilient_hems.control.mpc.dp import warm_up_kernels\n"
        "from resilient_hems.control.mpc.dp.passes import compiled\n"
        "from resilient_hems.control.mpc.problem import controller_model\n"
        "warm_up_kernels(controller_model(ScenarioConfig()))\n"
        "r = compiled().report()\n"
        "print(r['kind'], *sorted(r['entry_points']))\n"
        "print(*(e['cache_hits'] + e['cache_misses'] for e in r['entry_points'].values()))\n")
    chosen = _run_with_env(jit_code, HEMS_KERNELS="jit")
    assert chosen.returncode == 0, chosen.stderr
    kind, *rest = chosen.stdout.splitlines()
    assert kind.split() == ["jit", *sorted(ENTRY_POINTS)]
    assert all(int(n) >= 1 for n in rest[0].split())  # each compiled or loaded
    assert "Warning" not in chosen.stderr


def test_an_unknown_kernel_choice_is_refused(monkeypatch) -> None:
    monkeypatch.setenv("HEMS_KERNELS", "fast")
    with pytest.raises(native.KernelBuildError,
                       match="HEMS_KERNELS must be 'aot' or 'jit', got 'fast'"):
        native.kernels(KERNEL_SPEC)


def test_a_c_module_that_does_not_match_its_source_or_grid_is_not_used(monkeypatch) -> None:
    """An edit of _ckernels.c not rebuilt, or grid.py's constants or model_params' order
    changed under a built module: the JIT runs (with the warning), not stale C."""
    c = importlib.import_module(KERNEL_SPEC.c_module)
    assert passes._c_module_fits(c) is None
    good = {k: getattr(c, k) for k in ("SOURCE_SHA256", "PAR_INDEX", "CONSTANTS")}
    cases = [({"SOURCE_SHA256": "0" * 64}, "was built from another version of _ckernels.c"),
             ({"PAR_INDEX": {**good["PAR_INDEX"], "E_LO": 1, "E_HI": 0}},
              "indexes model_params otherwise than grid.py"),
             ({"CONSTANTS": {**good["CONSTANTS"], "BIG": 1e29}},
              "has other constants than grid.py"),
             ({"CONSTANTS": {}}, "has other constants than grid.py")]
    for change, why in cases:
        assert (passes._c_module_fits(SimpleNamespace(**{**good, **change})) or "").startswith(why)
    stale = dataclasses.replace(
        KERNEL_SPEC, check=lambda mod: passes._c_module_fits(
            SimpleNamespace(**{**good, "SOURCE_SHA256": "0" * 64})))
    monkeypatch.delenv("HEMS_KERNELS", raising=False)
    with pytest.warns(RuntimeWarning, match=r"its C extension .*_ckernels.* was built from "
                      r"another version of _ckernels.c: rebuild it \(pip install -e \.\)"):
        got = native.kernels(stale)
    assert got.kind == "jit" and "rebuild it" in got.detail
    monkeypatch.setenv("HEMS_KERNELS", "aot")
    with pytest.raises(native.KernelBuildError, match="was built from another version"):
        native.kernels(stale)
