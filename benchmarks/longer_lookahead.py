"""Issue 21, "Longer look-ahead": the MPC closed loop on the winter weekly windows of the
bundled year (the starts of ``hems resilience --every-days 7`` in November to February)
for sizes A and B, with the horizon as configured per case (24, 48, 72 h), perfect
forecasts (the default forecaster). The 24-h fine horizon with an hourly tail to 48 or
72 h was measured too (REPRODUCTION.md, "A longer look-ahead", at f5675e0) and removed.

Each task is built as ``hems resilience`` builds it (``studies.resilience.make_tasks`` on
the case's configuration) and run by its ``run_window``; one JSON line per (case, size,
window) goes to ``--out`` as it finishes, with the task's CPU seconds (this process's
``time.process_time``), so the solve cost of the cases is compared in the same run.
Resumable: a line already in ``--out`` is not run again. ``--shard i/k`` runs every k-th
task from the i-th (several processes on one file append whole lines).

    nice -n 19 python benchmarks/longer_lookahead.py --out /tmp/h4_rows.jsonl \
        --cases h24,h48,h72 --sizes A,B --shard 0/2
    python benchmarks/longer_lookahead.py --summary /tmp/h4_rows.jsonl   # the tables
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc import problem
from resilient_hems.control.mpc.dp import solver as dp_solver
from resilient_hems.studies import scenario as shared
from resilient_hems.studies.resilience import (
    ResilienceSpec,
    load_weather,
    make_tasks,
    run_window,
    study_base,
    weather_sha256,
)
from resilient_hems.systems import PAPER_SIZES

CASES = {
    "h24": {"horizon_steps": 144},
    "h48": {"horizon_steps": 288},
    "h72": {"horizon_steps": 432},
}
UNSCALED = {"h72_zeta100": {"horizon_steps": 432}}
"""Cases run with PRIORITY's zeta as it is at 24 h (problem.horizon_weights bypassed): what
the scaling of zeta with the horizon changes."""
CASES.update(UNSCALED)
WINTER = (11, 12, 1, 2)
KEEP = ("fridge_not_served_h_per_day", "secondary_not_served_pct", "solve_time_s_median",
        "solve_time_s_p95", "solve_time_s_max", "solve_time_s_mean", "fallback_steps",
        "previous_plan_steps", "time_limit_steps", "battery_min_wh", "fridge_max_c",
        "fridge_violation_h_per_day", "days", "steps")


SOLVE_CPU: list[float] = []
"""CPU seconds of each MPC solve of the task running (the solving thread's own clock, so
a loaded machine inflates it little, unlike the rows' wall-clock solve times)."""
_warm_call = dp_solver.WarmDP.__call__


def _timed(self, inputs):  # type: ignore[no-untyped-def]
    t0 = time.thread_time()
    plan = _warm_call(self, inputs)
    SOLVE_CPU.append(time.thread_time() - t0)
    return plan


dp_solver.WarmDP.__call__ = _timed  # type: ignore[method-assign]


_scaled = problem.horizon_weights


def _unscaled(name: str, n_steps: int) -> problem.Weights:
    return problem.WEIGHTS[name]


LABEL = {"h24": "24 h", "h48": "48 h", "h72": "72 h",
         "h72_zeta100": "72 h, zeta 100 (not scaled)"}


def summary(path: Path) -> None:
    """Print REPRODUCTION.md's tables from the rows: per size and case, then per window."""
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        raise SystemExit(f"{len(bad)} rows failed: {bad[:2]}")
    cases = [c for c in LABEL if any(r["case"] == c for r in rows)]
    by = {(r["case"], r["size"], r["start"][:10]): r for r in rows}
    sizes = sorted({r["size"] for r in rows})
    starts = sorted({r["start"][:10] for r in rows})
    print("| size | horizon | windows | fridge served throughout | hours not served, all "
          "windows | not served h/day p50 / max | secondary not served % mean | solve CPU "
          "ms p50 / p95 | CPU s a week | solve cost / 24 h |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in sizes:
        for c in cases:
            rs = [by[(c, s, d)] for d in starts if (c, s, d) in by]
            if not rs:
                continue
            hd = np.array([r["fridge_not_served_h_per_day"] for r in rs])
            hours = hd * np.array([r["days"] for r in rs])
            ok = int((hd == 0).sum())
            same = [d for d in starts if (c, s, d) in by and ("h24", s, d) in by]
            ratio = (sum(by[(c, s, d)]["solve_cpu_s_sum"] for d in same)
                     / sum(by[("h24", s, d)]["solve_cpu_s_sum"] for d in same)
                     if same else float("nan"))
            print(f"| {s} | {LABEL[c]} | {len(rs)} | {ok} ({100 * ok / len(rs):.0f} %) | "
                  f"{hours.sum():.1f} | {np.median(hd):.2f} / {hd.max():.2f} | "
                  f"{np.mean([r['secondary_not_served_pct'] for r in rs]):.1f} | "
                  f"{np.median([r['solve_cpu_ms_p50'] for r in rs]):.1f} / "
                  f"{np.median([r['solve_cpu_ms_p95'] for r in rs]):.1f} | "
                  f"{np.mean([r['cpu_s'] for r in rs]):.1f} | {ratio:.2f} |")
    print()
    print("| start | size | " + " | ".join(LABEL[c] for c in cases) + " |")
    print("|---|---|" + "---|" * len(cases))
    for d in starts:
        for s in sizes:
            cells = []
            for c in cases:
                r = by.get((c, s, d))
                cells.append("" if r is None else
                             f"{r['fridge_not_served_h_per_day'] * r['days']:.1f} / "
                             f"{r['secondary_not_served_pct']:.0f}")
            padded = any(by.get((c, s, d), {}).get("padded") for c in cases)
            print(f"| {d}{' (padded)' if padded else ''} | {s} | " + " | ".join(cells) + " |")


def solve_cost(cases: list[str]) -> None:
    """One cold solve (its CPU time and tracemalloc's peak: numpy's arrays are traced) and
    36 warm-started solves (CPU p50) per case, on system A from 2017-12-03 00:00, the
    battery half way, the fridge at 2 degC: the DP's cost and memory against the horizon."""
    import tracemalloc

    from resilient_hems.control.mpc.dp import WarmDP, solve_dp
    from resilient_hems.control.mpc.problem import HorizonInputs, controller_model
    from resilient_hems.exogenous import build_exogenous
    from resilient_hems.weather import BUNDLED_YEAR

    base = PAPER_SIZES["A"].apply(ScenarioConfig().updated(
        simulation={"start": "2017-12-03T00:00:00-05:00", "days": 1.0},
        controller={"horizon_steps": 432}, weather={"path": BUNDLED_YEAR}))
    exo = build_exogenous(base)
    for case in cases:
        m = controller_model(base.updated(controller=CASES[case]))
        n = m.lookahead_steps
        e_half = 0.5 * (m.battery.e_lo_wh + m.battery.e_hi_wh)

        def at(k: int, t0: float, e0: float, n: int = n) -> HorizonInputs:
            return HorizonInputs(t0, e0, exo.pv_wh[k:k + n], exo.t_house_c[k:k + n],
                                 exo.secondary_wh[k:k + n])

        solve_dp(m, at(0, 2.0, e_half))
        tracemalloc.start()
        c0 = time.process_time()
        plan = solve_dp(m, at(0, 2.0, e_half))
        cold = time.process_time() - c0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        warm, t0, e0, cpu = WarmDP(m), 2.0, e_half, []
        for k in range(37):
            c0 = time.process_time()
            p = _warm_call(warm, at(k, t0, e0))
            cpu.append(time.process_time() - c0)
            t0, e0 = float(p.t_fr_c[0]), float(p.e_bat_wh[0])
        print(f"{LABEL[case]}: {m.n} stages over {n} steps; cold solve {cold * 1e3:.1f} ms "
              f"CPU, warm p50 {np.median(cpu[1:]) * 1e3:.1f} ms CPU; "
              f"{plan.info['n_states']:.0f} cells, peak {peak / 1e6:.1f} MB", flush=True)


def main() -> None:
    shared.SHARED_STRETCHES = 4  # a year of inputs per look-ahead length, all kept
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path)
    ap.add_argument("--summary", type=Path, help="print the tables of these rows and stop")
    ap.add_argument("--solve-cost", action="store_true",
                    help="the cases' solve CPU and memory on one horizon, then stop")
    ap.add_argument("--cases", default="h24,h48,h72")
    ap.add_argument("--sizes", default="A,B")
    ap.add_argument("--months", default=",".join(map(str, WINTER)))
    ap.add_argument("--starts", default="", help="only these start dates (YYYY-MM-DD,...)")
    ap.add_argument("--shard", default="0/1")
    ap.add_argument("--limit", type=int, default=0, help="at most this many tasks")
    a = ap.parse_args()
    if a.summary is not None:
        summary(a.summary)
        return
    if a.solve_cost:
        solve_cost(a.cases.split(","))
        return
    if a.out is None:
        ap.error("--out is required")
    shard, shards = map(int, a.shard.split("/"))
    months = {int(m) for m in a.months.split(",")}
    starts = set(filter(None, a.starts.split(",")))
    done = set()
    if a.out.exists():
        for line in a.out.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done.add((r["case"], r["size"], r["start"]))
    sizes = tuple(PAPER_SIZES[s] for s in a.sizes.split(","))
    todo = []
    weather = None
    for case in a.cases.split(","):
        base = ScenarioConfig().updated(controller=CASES[case])
        if weather is None:
            weather = load_weather(study_base(base))
            digest = weather_sha256(weather)
        spec = ResilienceSpec(base=base, sizes=sizes, controllers=("mpc",), every_days=7)
        for t in make_tasks(spec, base, weather, digest):
            if int(t.start[5:7]) in months and (not starts or t.start[:10] in starts):
                todo.append((case, t))
    # window by window, the cases of a window one after the other: the cost of every case
    # is measured under the same load of the machine
    order = {c: i for i, c in enumerate(a.cases.split(","))}
    todo.sort(key=lambda ct: (ct[1].start, ct[1].size.name, order[ct[0]]))
    groups = sorted({(t.start, t.size.name) for _, t in todo})
    mine = {g for i, g in enumerate(groups) if i % shards == shard}
    todo = [(c, t) for c, t in todo if (t.start, t.size.name) in mine]
    todo = [(c, t) for c, t in todo if (c, t.size.name, t.start) not in done]
    if a.limit:
        todo = todo[:a.limit]
    print(f"{len(todo)} tasks to run (pid {os.getpid()})", flush=True)
    for case, task in todo:
        problem.horizon_weights = (  # type: ignore[assignment]
            _unscaled if case in UNSCALED else _scaled)
        SOLVE_CPU.clear()
        c0, w0 = time.process_time(), time.perf_counter()
        row = run_window(task, weather)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        solves = np.array(SOLVE_CPU) * 1e3
        out = {"case": case, "size": task.size.name, "start": task.start,
               "status": row.get("status"), "error": row.get("error"),
               "padded": row.get("weather_padded"),
               "cpu_s": cpu, "wall_s": wall, "solves": len(solves),
               "solve_cpu_ms_p50": float(np.median(solves)) if len(solves) else None,
               "solve_cpu_ms_p95": float(np.percentile(solves, 95)) if len(solves) else None,
               "solve_cpu_s_sum": float(solves.sum() / 1e3), **CASES[case],
               **{k: row.get(k) for k in KEEP}}
        with a.out.open("a") as f:
            f.write(json.dumps(out) + "\n")
        print(f"{case} {task.size.name} {task.start[:10]} {out['status']} "
              f"nsh/day={out['fridge_not_served_h_per_day']} cpu={cpu:.1f}s "
              f"solve p50={out['solve_cpu_ms_p50']} ms", flush=True)


if __name__ == "__main__":
    main()
