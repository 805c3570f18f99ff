"""The kernels built ahead of time (``dpaot``) against numba's JIT of the same source: the
same plans bit for bit, a process that never imports numba, the GIL released during a call,
calls of a type not built served by the JIT, and a build that cannot be done falling back
with a warning that says why."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_dp import _problems
from test_dp_kernels import _assert_same

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc import dpaot, dpcore
from resilient_hems.control.mpc.dp import DPGrid, WarmDP, solve_dp
from resilient_hems.control.mpc.problem import HorizonInputs, controller_model
from resilient_hems.exogenous import build_exogenous

MODEL = controller_model(ScenarioConfig())


@contextlib.contextmanager
def kernels(kind: str) -> Iterator[dpaot.Kernels]:
    """The passes run on ``kind``'s kernels ("aot" or "jit") inside the block."""
    saved = dpcore.compiled()
    chosen = dpaot._jit_kernels("test") if kind == "jit" else dpaot.kernels()
    assert chosen.kind == kind, chosen.detail
    dpcore._KERNELS = chosen
    try:
        yield chosen
    finally:
        dpcore._KERNELS = saved


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems(), st.sampled_from(["float32", "float64"]))
def test_built_kernels_plan_what_the_jit_plans(problem, dtype) -> None:
    """Random horizons and models (both value types): plans, J and pass counts equal."""
    model, inputs = problem
    grid = DPGrid(dtype=dtype)  # type: ignore[arg-type]
    with kernels("aot") as aot:
        a = solve_dp(model, inputs, grid)
    with kernels("jit"):
        b = solve_dp(model, inputs, grid)
    _assert_same(a, b)
    assert all(e["jit_calls"] == 0 for e in aot.report()["entry_points"].values())


def test_a_warm_day_of_the_irma_week_is_the_same_with_either_kernels() -> None:
    exo = build_exogenous(ScenarioConfig().updated(simulation={"days": 2.0}))
    n = MODEL.n

    def day(kind: str) -> list:
        with kernels(kind):
            warm, plans, t, e = WarmDP(MODEL), [], 1.55, 2097.4
            for k in range(0, 144, 4):
                plan = warm(HorizonInputs(t, e, exo.pv_wh[k:k + n], exo.t_house_c[k:k + n],
                                          exo.secondary_wh[k:k + n]))
                plans.append(plan)
                t, e = float(plan.t_fr_c[3]), float(plan.e_bat_wh[3])
            return plans

    for a, b in zip(day("aot"), day("jit"), strict=True):
        _assert_same(a, b)


def test_an_mpc_process_never_imports_numba() -> None:
    """The point of the build: a closed loop on the compiled passes without numba or
    llvmlite in the process."""
    code = (
        "import sys\n"
        "from resilient_hems.config import ScenarioConfig\n"
        "from resilient_hems.control.mpc.dpcore import compiled\n"
        "from resilient_hems.studies.scenario import run_scenario\n"
        "cfg = ScenarioConfig().updated(simulation={'days': 0.25})\n"
        "r = run_scenario(cfg, 'mpc')\n"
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
            np.full(n, 28.0), flows[::-1].copy(), dpcore.model_params(MODEL),
            np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.bool_))


def test_a_call_of_a_type_not_built_goes_to_the_jit_with_the_same_result() -> None:
    with kernels("aot") as aot:
        entry = aot.calls["rollout"]
        before = entry.misses  # type: ignore[attr-defined]
        strided = _rollout_args(50, stride=2)
        dense = tuple(np.array(a) if isinstance(a, np.ndarray) else a for a in strided)
        assert not strided[2].flags.c_contiguous
        aot.rollout(*strided)
        aot.rollout(*dense)
        assert entry.misses == before + 1  # type: ignore[attr-defined]
        for got, want in zip(strided[9:], dense[9:], strict=True):
            np.testing.assert_array_equal(got, want)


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


def test_a_built_kernel_releases_the_gil_while_it_runs() -> None:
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
    with kernels("aot") as aot:
        assert _counted_during(lambda: aot.rollout(*args)) > 0


def _run_with_env(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-W", "always", "-c", code],
                          env={**os.environ, **env}, capture_output=True, text=True)


def test_a_build_that_cannot_be_done_falls_back_to_the_jit_and_says_why(tmp_path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    code = ("from resilient_hems.control.mpc.dpcore import compiled\n"
            "print(compiled().kind)\n")
    out = _run_with_env(code, HEMS_KERNEL_CACHE=str(blocker / "kernels"))
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["jit"]
    assert "could not be built ahead of time" in out.stderr
    assert "cannot create the kernel cache" in out.stderr and "a_file" in out.stderr
    strict = _run_with_env(code, HEMS_KERNEL_CACHE=str(blocker / "kernels"),
                           HEMS_KERNELS="aot")
    assert strict.returncode != 0 and "KernelBuildError" in strict.stderr
    jit_code = (
        "from resilient_hems.config import ScenarioConfig\n"
        "from resilient_hems.control.mpc.dp import warm_up_kernels\n"
        "from resilient_hems.control.mpc.dpcore import compiled\n"
        "from resilient_hems.control.mpc.problem import controller_model\n"
        "warm_up_kernels(controller_model(ScenarioConfig()))\n"
        "r = compiled().report()\n"
        "print(r['kind'], *sorted(r['entry_points']))\n"
        "print(*(e['cache_hits'] + e['cache_misses'] for e in r['entry_points'].values()))\n")
    chosen = _run_with_env(jit_code, HEMS_KERNELS="jit")
    assert chosen.returncode == 0, chosen.stderr
    kind, *rest = chosen.stdout.splitlines()
    assert kind.split() == ["jit", *sorted(dpaot.ENTRY_POINTS)]
    assert all(int(n) >= 1 for n in rest[0].split())  # each compiled or loaded
    assert "Warning" not in chosen.stderr


def test_an_unknown_kernel_choice_is_refused(monkeypatch) -> None:
    monkeypatch.setenv("HEMS_KERNELS", "fast")
    with pytest.raises(dpaot.KernelBuildError,
                       match="HEMS_KERNELS must be 'aot' or 'jit', got 'fast'"):
        dpaot.kernels()


def test_a_failed_build_leaves_its_reason_and_is_not_retried(tmp_path, monkeypatch) -> None:
    """No half-written module; a note with the reason, which the next process reads
    instead of building again (every Dask worker of a study would)."""
    runs = []

    def failing(*args, **kwargs):
        runs.append(args)
        Path(args[0][-2], "half_written.o").write_text("x")
        return subprocess.CompletedProcess(args, 1, "", "Traceback\n...\nerror: no cc\n")

    monkeypatch.setattr(dpaot.subprocess, "run", failing)
    with pytest.raises(dpaot.KernelBuildError, match=r"the build failed \(error: no cc\)"):
        dpaot.ensure_built(tmp_path)
    name = dpaot.module_name(dpaot.digest())
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{name}.failed", f"{name}.lock"]
    with pytest.raises(dpaot.KernelBuildError, match=r"the build failed \(error: no cc\) "
                       r"\(an earlier build; delete .*\.failed to try again\)"):
        dpaot.ensure_built(tmp_path)
    assert len(runs) == 1
    assert runs[0][0][-1] == dpaot.digest()  # the child checks the sources it builds


def test_a_cached_module_that_does_not_load_is_built_again(tmp_path) -> None:
    """A truncated .so (a disk that filled up, say) is caught by its checksum before it is
    loaded (loading it would kill the process with SIGBUS) and replaced by a new build,
    rather than leaving the process on the JIT for good; the build is faked by a copy of
    the good one."""
    good, _ = dpaot.ensure_built()
    shutil.copytree(good, tmp_path / good.name)
    broken = next((tmp_path / good.name).glob("*.so"))
    broken.write_bytes(broken.read_bytes()[:1000])
    code = ("import shutil\n"
            "from pathlib import Path\n"
            "from resilient_hems.control.mpc import dpaot\n"
            "def fake(out, key):\n"
            f"    shutil.copytree({str(good)!r}, out, dirs_exist_ok=True)\n"
            "dpaot._build_in_subprocess = fake\n"
            "k = dpaot.kernels()\n"
            "print(k.kind, '|', k.detail)\n")
    out = _run_with_env(code, HEMS_KERNEL_CACHE=str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ("aot | built ahead of time now (the cached module did not "
                                  "load)"), out.stderr
    assert next((tmp_path / good.name).glob("*.so")).stat().st_size > 1000


def test_the_digest_follows_the_source_and_the_cpu(tmp_path) -> None:
    src = tmp_path / "k.py"
    src.write_text("a = 1\n")
    first = dpaot.digest((src,), cpu="x")
    assert dpaot.digest((src,), cpu="x") == first
    assert dpaot.digest((src,), cpu="y") != first
    src.write_text("a = 2\n")
    assert dpaot.digest((src,), cpu="x") != first


@pytest.mark.parametrize("value, key", [
    (np.zeros(3), "float64[1C]"),
    (np.zeros((2, 3), dtype=np.float32), "float32[2C]"),
    (np.zeros((3, 2)).T, "float64[2F]"),
    (np.zeros(6)[::2], "float64[1A]"),
    (True, "bool"), (np.bool_(False), "bool"), (3, "int64"), (2.5, "float64"),
    (np.float32(1.0), "float32"),
])
def test_type_keys_tell_apart_what_numba_tells_apart(value, key) -> None:
    assert dpaot.type_key(value) == key
    ro = np.zeros(2)
    ro.flags.writeable = False
    assert dpaot.type_key(ro) == "float64[1Cr]"
    assert dpaot.type_key(np.zeros(2, dtype=">f8")) == "float64[1CS]"  # never built


def test_numba_types_and_values_get_the_same_keys() -> None:
    """The build files each signature under ``_numba_key`` of numba's types, a call looks
    it up under ``type_key`` of its values: the two agree on the types the passes use
    (that the passes never miss is checked by ``jit_calls`` above)."""
    from numba import typeof

    values = [np.zeros(3), np.zeros((2, 2), dtype=np.float32), np.zeros(3, dtype=np.int64),
              np.zeros(2, dtype=np.bool_), 1.0, 2, True]
    for v in values:
        assert dpaot._numba_key(typeof(v)) == dpaot.type_key(v)


def test_a_build_left_by_a_killed_process_is_cleared_by_the_next(tmp_path, monkeypatch) -> None:
    name = dpaot.module_name(dpaot.digest())
    (tmp_path / f".{name}-left").mkdir()
    (tmp_path / f".{name}-left" / "half.o").write_text("x")

    def fake(out: Path, key: str) -> None:
        (out / "manifest.json").write_text("{}")

    monkeypatch.setattr(dpaot, "_build_in_subprocess", fake)
    folder, build_s = dpaot.ensure_built(tmp_path)
    assert build_s is not None and (folder / "manifest.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [name, f"{name}.lock"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")
def test_the_build_process_dies_with_the_process_that_started_it(tmp_path) -> None:
    """What the build subprocess does first: a parent killed with SIGKILL takes it along
    (else it would run on for its 25 s, writing into the cache)."""
    pid_file = tmp_path / "child.pid"
    child = ("import os, time\n"
             "from resilient_hems.control.mpc.dpaot import _die_with_parent\n"
             "_die_with_parent()\n"
             f"open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
             "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c",
                               f"import subprocess, sys; subprocess.run([sys.executable, "
                               f"'-c', {child!r}])"])
    deadline = time.monotonic() + 30
    while not pid_file.exists() or not pid_file.read_text():
        assert time.monotonic() < deadline and parent.poll() is None
        time.sleep(0.05)
    grandchild = int(pid_file.read_text())
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 5
    while Path(f"/proc/{grandchild}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not Path(f"/proc/{grandchild}").exists()
