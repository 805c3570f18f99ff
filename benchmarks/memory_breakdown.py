"""Where an MPC process's memory goes: peak RSS (``ru_maxrss``) after each import and
step of a 1-day closed loop, in a fresh interpreter per kernel choice.

    python benchmarks/memory_breakdown.py            # the compiled DP (its C kernels)
    HEMS_KERNELS=jit python benchmarks/memory_breakdown.py   # its kernels on numba's JIT
    python benchmarks/memory_breakdown.py numpy      # the numpy DP (solver dp_numpy)

Each line is "step: +delta MB = peak MB". Numbers are for the machine and versions it
runs on (BENCHMARKS.md, "Memory", quotes one run)."""

from __future__ import annotations

import importlib
import resource
import sys


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    kind = "mpc_numpy" if sys.argv[1:] == ["numpy"] else "mpc"
    last = peak_mb()
    print(f"interpreter: {last:.1f} MB")

    def step(name: str) -> None:
        nonlocal last
        now = peak_mb()
        print(f"{name}: +{now - last:.1f} = {now:.1f} MB")
        last = now

    for module in ("numpy", "pandas", "pydantic", "scipy.linalg", "scipy.integrate", "pvlib",
                   "resilient_hems.studies.scenario"):
        importlib.import_module(module)
        step(f"import {module}")
    from resilient_hems.config import ScenarioConfig
    from resilient_hems.control.factory import make_controller, resolve
    from resilient_hems.exogenous import build_exogenous
    from resilient_hems.sim.loop import run_closed_loop

    cfg = ScenarioConfig().updated(simulation={"days": 1.0})
    exo = build_exogenous(cfg)
    step("build the inputs (weather read, PV, house)")
    controller = make_controller(resolve(cfg, kind))
    step(f"build the {kind} controller" + (" (kernels loaded)" if kind == "mpc" else ""))
    run_closed_loop(cfg, controller, exo)
    step("run the 1-day closed loop")
    kernels = ""
    if kind == "mpc":
        from resilient_hems.control.mpc.dp.passes import compiled

        kernels = f"kernels: {compiled().kind}; "
    print(f"{kernels}numba loaded: {'numba' in sys.modules}; peak {peak_mb():.1f} MB")


if __name__ == "__main__":
    main()
