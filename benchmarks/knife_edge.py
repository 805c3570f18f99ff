"""Issue 21, "Knife-edge nights": the MPC's closed loop on system A's 53 weekly windows (the
windows, inputs and scenarios of ``hems resilience --sizes A --controllers mpc
--every-days 7``, built by ``studies.resilience.make_tasks``) under a controller option
(``--set controller.dp_grid_scale=2``, any ``[controller]`` field), one JSON line per
window as it completes (resumable: a window already in ``--out`` is skipped).

    PYTHONPATH=src python benchmarks/knife_edge.py run --label s1 --out runs/s1.jsonl
    PYTHONPATH=src python benchmarks/knife_edge.py run --label s2 --out runs/s2.jsonl \\
        --set controller.dp_grid_scale=2 --timeseries runs/ts
    PYTHONPATH=src python benchmarks/knife_edge.py run --label s4 --out runs/s4.jsonl \\
        --set controller.dp_grid_scale=4 --windows 3,7,48
    PYTHONPATH=src python benchmarks/knife_edge.py table runs/*.jsonl

``--windows`` takes window indices (0 = 2017-01-01, ..., 52 = 2017-12-31) or ISO dates of
their starts; ``--timeseries DIR`` also writes each run's step records to
``DIR/LABEL/START.parquet`` (for the step-by-step comparison, ``knife_edge_steps.py``).

A row: the label and the options, the window (index, start), ``fridge_ok`` (fridge served
throughout: ``fridge_not_served_h_per_day == 0``, the year study's criterion),
``fridge_not_served_h`` (hours in the week), ``fridge_served_h`` (hours to the first fridge
step not served; the run's length if none, ``hems survival``'s ``fridge_served_h``),
``secondary_not_served_pct``, the solve times (ms, p50 / p95 / max over the solved steps),
the food verdicts, the battery's minimum, the steps not commanded by a fresh plan, and the
run's wall and CPU seconds. ``table`` prints per label the windows served throughout and
the medians, and per window the labels side by side.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import time
import tomllib
from collections import defaultdict
from pathlib import Path
from typing import Any

from resilient_hems.config import ScenarioConfig, load_config
from resilient_hems.studies.resilience import (
    ResilienceSpec,
    load_weather,
    make_tasks,
    study_base,
    weather_sha256,
)
from resilient_hems.studies.scenario import extend_scenario, run_scenario, shared_exogenous
from resilient_hems.studies.survival import survival_times
from resilient_hems.systems import PAPER_SIZES


def _commit() -> str:
    try:
        root = Path(__file__).resolve().parent.parent
        return subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def parse_sets(items: list[str]) -> dict[str, dict[str, Any]]:
    """``section.field=TOMLVALUE`` items as a layer's sections."""
    sections: dict[str, dict[str, Any]] = defaultdict(dict)
    for item in items:
        name, _, value = item.partition("=")
        section, _, field = name.strip().partition(".")
        if not section or not field or not value:
            raise SystemExit(f"--set {item!r}: write section.field=value")
        sections[section][field] = tomllib.loads(f"v = {value}")["v"]
    return dict(sections)


def select(tasks: list[Any], spec: str | None) -> list[tuple[int, Any]]:
    indexed = list(enumerate(tasks))
    if not spec:
        return indexed
    chosen = []
    for part in spec.split(","):
        part = part.strip()
        if part.isdigit():
            chosen.append(indexed[int(part)])
        else:
            chosen.extend(it for it in indexed if it[1].start[:10] == part)
    return chosen


def done_starts(out: Path, label: str) -> set[str]:
    if not out.exists():
        return set()
    done = set()
    for line in out.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill: its window runs again
        if row.get("label") == label:
            done.add(row["start"])
    return done


def run_one(task: Any, index: int, label: str, sections: dict[str, Any], weather: Any,
            ts_dir: Path | None) -> dict[str, Any]:
    scenario = task.scenario if not sections else extend_scenario(
        task.scenario, [(f"knife-edge {label}", sections)])
    cfg = scenario.config
    t0, c0 = time.perf_counter(), time.process_time()
    parquet = None
    if ts_dir is not None:
        (ts_dir / label).mkdir(parents=True, exist_ok=True)
        parquet = ts_dir / label / f"{task.start[:10]}.parquet"
        if parquet.is_dir():  # a killed run's parts: the sink would add to them
            shutil.rmtree(parquet)
        elif parquet.exists():
            parquet.unlink()
    run = run_scenario(scenario, weather, exogenous=shared_exogenous(cfg, weather),
                       parquet=parquet)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    m = run.metrics
    surv = survival_times(run.timeseries, m, cfg.simulation.step_s, cfg.fridge.t_high_c)
    days = float(m["days"])
    return {
        "label": label, "options": sections, "window": index, "start": task.start,
        "fridge_ok": bool(m["fridge_not_served_h_per_day"] == 0.0),
        "fridge_not_served_h": float(m["fridge_not_served_h_per_day"]) * days,
        "fridge_not_served_h_per_day": float(m["fridge_not_served_h_per_day"]),
        "fridge_served_h": float(surv["fridge_served_h"]),
        "fridge_first_not_served": surv["fridge_first_not_served"],
        "secondary_not_served_pct": float(m["secondary_not_served_pct"]),
        "secondary_served_wh": float(m["secondary_served_wh"]),
        "solve_ms_p50": 1e3 * float(m["solve_time_s_median"]),
        "solve_ms_p95": 1e3 * float(m["solve_time_s_p95"]),
        "solve_ms_max": 1e3 * float(m["solve_time_s_max"]),
        "food_safe_usda": m.get("food_safe_usda"), "food_safe_cdc": m.get("food_safe_cdc"),
        # "safe so far" (a spell still adding up at the end) is not safe in the studies'
        # shares (resilience_results.safe_verdicts)
        "food_usda_open_at_end": m.get("food_usda_open_at_end"),
        "food_cdc_open_at_end": m.get("food_cdc_open_at_end"),
        "fridge_violation_h_per_day": float(m["fridge_violation_h_per_day"]),
        "battery_min_wh": float(m["battery_min_wh"]),
        "battery_final_wh": float(m["battery_final_wh"]),
        "fallback_steps": int(m["fallback_steps"]),
        "previous_plan_steps": int(m["previous_plan_steps"]),
        "safe_default_steps": int(m["safe_default_steps"]),
        "time_limit_steps": int(m["time_limit_steps"]),
        "wall_s": wall, "cpu_s": cpu, "commit": _commit(), "pid": os.getpid(),
    }


def cmd_run(args: argparse.Namespace) -> None:
    base = load_config(args.config) if args.config else ScenarioConfig()
    spec = ResilienceSpec(base=base, sizes=(PAPER_SIZES[args.size],), controllers=("mpc",),
                          days=args.days, every_days=args.every_days)
    weather = load_weather(study_base(base))
    tasks = make_tasks(spec, base, weather, weather_sha256(weather))
    sections = parse_sets(args.set)
    todo = select(tasks, args.windows)
    done = done_starts(args.out, args.label)
    todo = [(i, t) for i, t in todo if t.start not in done]
    print(f"{args.label}: {len(todo)} windows to run ({len(done)} done in {args.out}); "
          f"options {sections}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for i, task in todo:
        if task.scenario is None:
            raise SystemExit(f"window {task.start}: {task.invalid}")
        row = run_one(task, i, args.label, sections, weather, args.timeseries)
        with args.out.open("a") as f:
            f.write(json.dumps(row, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
        print(f"{args.label} #{i:2d} {task.start[:10]} served={row['fridge_ok']!s:5} "
              f"not served {row['fridge_not_served_h']:5.2f} h, first at "
              f"{row['fridge_served_h']:6.1f} h, secondary {row['secondary_not_served_pct']:5.1f}"
              f" %, solve p50/p95 {row['solve_ms_p50']:.1f}/{row['solve_ms_p95']:.1f} ms, "
              f"cpu {row['cpu_s']:.1f} s", flush=True)


def read_rows(paths: list[Path]) -> list[dict[str, Any]]:
    rows = []
    for p in paths:
        for line in p.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def _median(xs: list[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return math.nan if not n else (s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2]))


def cmd_table(args: argparse.Namespace) -> None:
    rows = read_rows(args.jsonl)
    by_label: dict[str, dict[str, dict[str, Any]]] = defaultdict(dict)
    for r in rows:
        by_label[r["label"]][r["start"]] = r  # the last row of a window wins
    labels = list(by_label)
    print("| label | windows run | served throughout | fridge served >= 1 / 3 / 7 d | "
          "not served h (sum) | secondary not served % p50 / mean | solve ms p50 / p95 "
          "(median over windows) | cpu s |")
    print("|---|---|---|---|---|---|---|---|")
    for lab in labels:
        rs = list(by_label[lab].values())
        ok = sum(r["fridge_ok"] for r in rs)
        surv = " / ".join(str(sum(r["fridge_served_h"] >= h - 1e-9 for r in rs))
                          for h in (24.0, 72.0, 168.0))
        sec = [r["secondary_not_served_pct"] for r in rs]
        print(f"| {lab} | {len(rs)} | {ok} | {surv} | "
              f"{sum(r['fridge_not_served_h'] for r in rs):.2f} | "
              f"{_median(sec):.1f} / {sum(sec) / len(sec):.1f} | "
              f"{_median([r['solve_ms_p50'] for r in rs]):.1f} / "
              f"{_median([r['solve_ms_p95'] for r in rs]):.1f} | "
              f"{sum(r['cpu_s'] for r in rs):.0f} |")
    ref = labels[0]
    print()
    print(f"Paired with {ref}, on the windows each label ran: served throughout there under "
          f"{ref} -> under the label (gained, lost), and the mean change in secondary not "
          "served [points]:")
    print()
    print(f"| label | windows | served: {ref} -> label | gained | lost | secondary not served "
          "mean change |")
    print("|---|---|---|---|---|---|")
    for lab in labels[1:]:
        both = [s for s in by_label[lab] if s in by_label[ref]]
        a = [by_label[ref][s] for s in both]
        b = [by_label[lab][s] for s in both]
        gained = sum(not x["fridge_ok"] and y["fridge_ok"] for x, y in zip(a, b, strict=True))
        lost = sum(x["fridge_ok"] and not y["fridge_ok"] for x, y in zip(a, b, strict=True))
        d = [y["secondary_not_served_pct"] - x["secondary_not_served_pct"]
             for x, y in zip(a, b, strict=True)]
        print(f"| {lab} | {len(both)} | {sum(x['fridge_ok'] for x in a)} -> "
              f"{sum(y['fridge_ok'] for y in b)} | {gained} | {lost} | "
              f"{(sum(d) / len(d) if d else math.nan):+.2f} |")
    starts = sorted({s for d in by_label.values() for s in d})
    print()
    print("| # | start | " + " | ".join(f"{lab}: served / h not served / first h / sec %"
                                          for lab in labels) + " |")
    print("|---|---|" + "---|" * len(labels))
    for s in starts:
        cells = []
        for lab in labels:
            r = by_label[lab].get(s)
            cells.append("" if r is None else (
                f"{'yes' if r['fridge_ok'] else 'no'} / {r['fridge_not_served_h']:.2f} / "
                f"{r['fridge_served_h']:.1f} / {r['secondary_not_served_pct']:.1f}"))
        idx = next(by_label[lab][s]["window"] for lab in labels if s in by_label[lab])
        if args.differing and len({c.split(" /")[0] for c in cells if c}) < 2 and not any(
                c.startswith("no") for c in cells):
            continue
        print(f"| {idx} | {s[:10]} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--label", required=True)
    r.add_argument("--out", type=Path, required=True, help="JSON lines, appended")
    r.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    r.add_argument("--windows", default=None, help="indices or ISO dates, comma-separated")
    r.add_argument("--size", default="A")
    r.add_argument("--days", type=float, default=7.0)
    r.add_argument("--every-days", type=int, default=7)
    r.add_argument("--config", type=Path, default=None)
    r.add_argument("--timeseries", type=Path, default=None)
    t = sub.add_parser("table")
    t.add_argument("jsonl", type=Path, nargs="+")
    t.add_argument("--differing", action="store_true",
                   help="per window: only windows not served under some label")
    args = ap.parse_args()
    (cmd_run if args.cmd == "run" else cmd_table)(args)


if __name__ == "__main__":
    main()
