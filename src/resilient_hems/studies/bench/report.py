"""The benchmark's tables, for the CLI (rich) and for BENCHMARKS.md (markdown)."""

from __future__ import annotations

from typing import Any


def _ms(x: float | None) -> str:
    if x is None:
        return ""
    return f"{1e3 * x:.0f}" if x >= 0.1 else f"{1e3 * x:.1f}"


def _slash(*xs: str) -> str:
    return "" if all(not x for x in xs) else "/".join(xs)


def _num(x: Any, fmt: str) -> str:
    if x is None:
        return ""
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x, fmt)


CASE_COLUMNS = ("case", "days", "solver", "build s", "solve ms p50/p95/p99/max", "max gap",
                "TL/FB", "loop s", "viol. h/day", "sec. n.s. %", "RSS MB")
"""TL/FB: solves that hit the time limit / steps not commanded by a fresh plan; viol.: fridge
outside the band; sec. n.s.: secondary load not served; RSS: peak of the case's process."""
COMPARE_COLUMNS = ("case", "method", "n", "ms p50/p95/max", "build ms", "solver gap p50/max",
                   "TL", "J gap vs bound p50/max", "J gap vs best p50/max",
                   "time ratio p50 vs (a)")


def fmt_gap(x: float | None) -> str:
    if x is None:
        return ""
    p = 100.0 * x
    if p >= 10:
        return f"{p:.0f}%"
    return f"{p:.2g}%" if p >= 0.01 else "<0.01%"


def case_rows(result: dict[str, Any]) -> list[list[str]]:
    rows = []
    for c in result["cases"]:
        times = _slash(*(_ms(c[k]) for k in ("solve_time_median_s", "solve_time_p95_s",
                                              "solve_time_p99_s", "solve_time_max_s")))
        rows.append([
            c["name"], f"{c['days']:g}", c["solver"], f"{c['build_s']:.3f}", times,
            fmt_gap(c.get("max_gap")), f"{c['n_time_limit']}/{c['n_fallbacks']}",
            f"{c['closed_loop_s']:.1f}", f"{c['fridge_violation_h_per_day']:.4f}",
            f"{c['secondary_not_served_pct']:.2f}", f"{c['peak_rss_mb']:.0f}",
        ])
    return rows


METHOD_LABELS = {"shipped": "(a) shipped", "dp_fine": "DP, grid 4x finer",
                 "reference": "HiGHS reference",
                 "pulp_highs": "(b) PuLP + HiGHS", "pulp_cbc": "(c) PuLP + CBC",
                 "dp_numpy": "the same DP on numpy passes (solver before the kernels)",
                 "highs_lp": "HiGHS LP relaxation (bound only, no plan)"}


def compare_rows(result: dict[str, Any]) -> list[list[str]]:
    rows = []
    for comp in result["comparisons"]:
        for key, s in comp["stats"].items():
            ratio = comp["ratio_median_time"].get(key)
            label = METHOD_LABELS[key]
            if key == "shipped":
                label += f" ({comp['solver_shipped']})"
            rows.append([
                comp["case"], label, str(s["n"]),
                _slash(*(_ms(s[k]) for k in ("time_median_s", "time_p95_s", "time_max_s"))),
                _ms(s["build_median_s"]),
                _slash(fmt_gap(s["solver_gap_median"]), fmt_gap(s["solver_gap_max"])),
                str(s["n_time_limit"]),
                _slash(fmt_gap(s["gap_vs_bound_median"]), fmt_gap(s["gap_vs_bound_max"])),
                _slash(fmt_gap(s["gap_vs_best_median"]), fmt_gap(s["gap_vs_best_max"])),
                "" if ratio is None else f"{ratio:.2g}x" if ratio < 10 else f"{ratio:.0f}x",
            ])
    return rows


def target_rows(result: dict[str, Any]) -> list[list[str]]:
    def show(v: Any) -> str:
        if isinstance(v, bool):
            return str(v).lower()
        if isinstance(v, float):
            return f"{v:.4g}"
        return "" if v is None else str(v)

    return [[t["name"], show(t["value"]), t["target"],
             {True: "PASS", False: "FAIL", None: "not run"}[t["pass"]]]
            for t in result["targets"]]


TARGET_COLUMNS = ("target", "value", "required", "")
QUALITY_COLUMNS = ("check (1 day)", "shipped", "reference", "difference", "tolerance", "")


def quality_rows(result: dict[str, Any]) -> list[list[str]]:
    q = result.get("quality")
    if not q:
        return []
    cl, ok = q["closed_loop"], q["checks"]
    og = q["objective_gap"]
    mark = {True: "PASS", False: "FAIL"}
    return [
        ["fridge violation h/day", f"{cl['shipped']['fridge_violation_h_per_day']:.4f}",
         f"{cl['reference']['fridge_violation_h_per_day']:.4f}",
         f"{cl['fridge_violation_diff_h_per_day']:.4f}",
         f"{cl['fridge_violation_tol_h_per_day']:.4f} (1 step)",
         mark[ok["fridge_violation_match"]]],
        ["secondary not served %", f"{cl['shipped']['secondary_not_served_pct']:.2f}",
         f"{cl['reference']['secondary_not_served_pct']:.2f}",
         f"{cl['secondary_not_served_diff_pct']:.2f} "
         f"({cl['secondary_not_served_diff_steps']} steps)",
         f"{cl['secondary_not_served_tol_pct']:.2f}", mark[ok["secondary_not_served_match"]]],
        [f"J gap vs best J found, {og['n_samples']} solves p50/p95/max",
         _slash(fmt_gap(og["median"]), fmt_gap(og["p95"]), fmt_gap(og["max"])), "", "",
         f"<= {fmt_gap(q['guarantee_rel_gap'])}", mark[ok["objective_within_guarantee"]]],
        ["J gap vs HiGHS bound p50/max (proven within the guarantee)",
         _slash(fmt_gap(og["vs_bound_median"]), fmt_gap(og["vs_bound_max"])), "", "",
         f"{og['n_proven_within_guarantee']}/{og['n_samples']}", "reported"],
    ]


EVERY_COLUMNS = ("every solve of the mpc loop", "value")


def every_solve_rows(result: dict[str, Any]) -> list[list[str]]:
    e = result.get("every_solve")
    if not e:
        return []
    worst = ", ".join(f"step {w['step']}: {fmt_gap(w['gap_vs_fine'])}" for w in e["worst"][:3])
    rows = [
        ["solves checked / used", f"{e['n_compared']} / {e['n_solves']} (every "
                                  f"{e['check_every']})"],
        ["J gap vs the finer grid p50/p95/max",
         _slash(fmt_gap(e["gap_median"]), fmt_gap(e["gap_p95"]), fmt_gap(e["gap_max"]))],
        ["solves better than the finer grid", str(e["n_better_than_fine"])],
        ["solves above the guarantee", str(e["n_above_guarantee"])],
        ["worst", worst],
        ["finer grid ms p50 (cold)", _ms(e["fine_time_median_s"])],
    ]
    if e.get("certify_limit_s") is not None:
        open_ = ", ".join(f"step {r['step']}: {fmt_gap(r['gap_vs_bound'])}"
                          for r in e["not_certified"][:3])
        rows += [
            [f"proven within the guarantee by HiGHS ({e['certify_limit_s']:g} s each)",
             f"{e['n_certified']} / {e['n_checked']}"],
            ["J gap vs HiGHS bound p50/max",
             _slash(fmt_gap(e["certified_gap_median"]), fmt_gap(e["certified_gap_max"]))],
            ["not proven (worst)", open_],
            ["solves where HiGHS found a better plan / max J gap to it",
             f"{e['n_highs_better']} / {fmt_gap(e['gap_vs_highs_max'])}"],
            ["HiGHS ms p50", _ms(e["highs_time_median_s"])],
        ]
    return rows


KERNEL_COLUMNS = ("compiled kernels", "value")


def kernel_rows(result: dict[str, Any]) -> list[list[str]]:
    """The kernels' first call in the bench process (counted once: a build or a JIT
    compile there is cached on disk, and each case process loads them in its build
    step)."""
    k = result.get("kernels")
    if not k:
        return []
    entries = k["entry_points"].values()
    if k.get("kind") == "aot":
        how = (f"{k.get('detail')} ({sum(e['jit_calls'] for e in entries)} calls left to "
               "numba's JIT)")
        return [["first call s", f"{k['first_call_s']:.2f}"], ["how", how],
                ["module", str(k.get("path"))]]
    misses = sum(e["cache_misses"] for e in entries)
    hits = sum(e["cache_hits"] for e in entries)
    how = (f"numba's JIT: compiled ({misses} entry points), then cached on disk" if misses
           else f"numba's JIT: loaded from the disk cache ({hits} entry points)")
    return [["first call s", f"{k['first_call_s']:.2f}"], ["how", how],
            ["why the JIT", str(k.get("detail"))]]


def grid_rows(result: dict[str, Any]) -> list[list[str]]:
    """Cases whose battery made the DP coarsen its full-range pass."""
    rows = []
    for c in result["cases"]:
        g = c.get("dp_grid")
        if g and g["coarsened"]:
            asked = g["full_range_e_step_asked_wh"]
            rows.append([f"{c['name']}: full-range E spacing (asked {asked:g} Wh)",
                         f"{g['full_range_e_step_wh']:.1f} Wh, {g['full_range_cells']} cells "
                         f"(capped); tube +-{g['tube_half_width_wh']:g} Wh at "
                         f"{g['tube_e_step_wh']:g} Wh"])
    return rows


def tables(result: dict[str, Any]) -> list[tuple[str, tuple[str, ...], list[list[str]]]]:
    """(title, columns, rows) of every table, for the CLI (rich) and for markdown."""
    out = [("Closed-loop cases", CASE_COLUMNS, case_rows(result))]
    if result.get("kernels"):
        out.append(("Compiled kernels and grids", KERNEL_COLUMNS,
                    kernel_rows(result) + grid_rows(result)))
    if result["comparisons"]:
        first = result["comparisons"][0]
        out.append((f"Same horizons (every {first['sample_every']} steps of the shipped loop): "
                    f"(a) vs (b) vs (c), limit {first['limit_s']:g} s, gap "
                    f"{first['mip_rel_gap']:g}",
                    COMPARE_COLUMNS, compare_rows(result)))
    if result.get("quality"):
        out.append((f"Quality check against {result['quality']['reference_method']}",
                     QUALITY_COLUMNS, quality_rows(result)))
    if result.get("every_solve"):
        out.append((f"Every solve against {result['every_solve']['reference']} at the same "
                    "measured state", EVERY_COLUMNS, every_solve_rows(result)))
    out.append(("Targets (default MPC)", TARGET_COLUMNS, target_rows(result)))
    return out


def markdown(result: dict[str, Any]) -> str:
    """All tables as markdown."""
    parts = []
    for title, cols, rows in tables(result):
        parts.append(f"**{title}**\n")
        parts.append("| " + " | ".join(cols) + " |")
        parts.append("|" + "---|" * len(cols))
        parts += ["| " + " | ".join(r) + " |" for r in rows]
        parts.append("")
    return "\n".join(parts)
