"""REPRODUCTION.md's survival tables from ``hems survival``'s ``survival.json`` files.

``sizes``: per size and controller its cost, resilience hours and the share of starts
surviving each duration by each criterion. ``gain``: where the MPC's advantage over the
baseline is largest, by start month and by start hour (the mean resilience hours of
``by_month_hour``, each cell weighted by its starts). ``compare``: several studies of the
same starts side by side (e.g. the DP's grid at 1x, 2x, 4x), as ``sizes`` for one size
and controller.

    python benchmarks/survival_tables.py sizes DIR/survival.json --hours 24,72,168
    python benchmarks/survival_tables.py gain DIR/survival.json --size A
    python benchmarks/survival_tables.py compare 1x=D1/survival.json 2x=D2/survival.json \
        --size A --controller mpc --hours 24,72,168
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import pandas as pd

CRITERIA = ("p_fridge_served", "p_food_safe_usda", "p_food_safe_cdc")


def _load(path: str) -> dict[str, Any]:
    return json.loads(Path(path).read_text())


def _weighted_mean(cells: pd.DataFrame, by: str) -> pd.Series:
    total = (cells["resilience_h_mean"] * cells["n_starts"]).groupby(cells[by]).sum()
    return total / cells.groupby(by)["n_starts"].sum()


def gain(path: str, size: str) -> None:
    """Mean resilience hours of each controller and the MPC's gain, by month and hour."""
    cells = pd.DataFrame(_load(path)["by_month_hour"])
    cells = cells[cells["size"] == size]
    for by in ("month", "start_hour"):
        means = {c: _weighted_mean(g, by) for c, g in cells.groupby("controller")}
        starts = cells[cells["controller"] == "mpc"].groupby(by)["n_starts"].sum()
        table = pd.DataFrame({"starts": starts, "baseline_h": means["baseline"],
                              "mpc_h": means["mpc"]})
        table["gain_h"] = table["mpc_h"] - table["baseline_h"]
        print(f"\n| {by} | starts | baseline h | mpc h | gain h |\n|---|---|---|---|---|")
        for key, row in table.iterrows():
            print(f"| {key} | {row['starts']:.0f} | {row['baseline_h']:.1f} | "
                  f"{row['mpc_h']:.1f} | {row['gain_h']:+.1f} |")
        best = table["gain_h"].idxmax()
        print(f"largest gain: {by} {best} ({table.loc[best, 'gain_h']:+.1f} h); smallest: "
              f"{table['gain_h'].idxmin()} ({table['gain_h'].min():+.1f} h)")


def _header(first: str, hours: list[int]) -> None:
    print(f"| {first} | starts | resilience h min / mean / max | "
          + " | ".join(f"{h} h fridge / USDA / CDC" for h in hours) + " |")
    print("|---|---|---|" + "---|" * len(hours))


def _row(label: str, data: dict[str, Any], size: str, controller: str,
         hours: list[int]) -> None:
    res = next(e for e in data["resilience"]
               if e["size"] == size and e["controller"] == controller)
    at = {c["duration_h"]: c for c in data["curves"]
          if c["size"] == size and c["controller"] == controller}
    shares = [" / ".join(f"{100 * at[h][k]:.1f} %" for k in CRITERIA) for h in hours]
    print(f"| {label} | {res['n_starts']} | {res['resilience_h_min']:.1f} / "
          f"{res['resilience_h_mean']:.1f} / {res['resilience_h_max']:.1f} | "
          + " | ".join(shares) + " |")


def sizes(path: str, hours: list[int]) -> None:
    """One row per size and controller of one study."""
    data = _load(path)
    _header("size (cost), controller", hours)
    for e in data["resilience"]:
        _row(f"{e['size']} (${e['cost_usd']:.0f}), {e['controller']}", data, e["size"],
             e["controller"], hours)


def compare(labelled: list[str], size: str, controller: str, hours: list[int]) -> None:
    """The shares surviving each of ``hours``, one row per labelled study."""
    _header("study", hours)
    for item in labelled:
        label, _, path = item.partition("=")
        _row(label, _load(path), size, controller, hours)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    z = sub.add_parser("sizes")
    z.add_argument("path")
    g = sub.add_parser("gain")
    g.add_argument("path")
    g.add_argument("--size", default="A")
    c = sub.add_parser("compare")
    c.add_argument("studies", nargs="+", help="LABEL=PATH/survival.json")
    c.add_argument("--size", default="A")
    c.add_argument("--controller", default="mpc")
    for p in (z, c):
        p.add_argument("--hours", default="24,72,168")
    args = parser.parse_args()
    if args.command == "gain":
        gain(args.path, args.size)
        return
    hours = [int(h) for h in args.hours.split(",")]
    if args.command == "sizes":
        sizes(args.path, hours)
    else:
        compare(args.studies, args.size, args.controller, hours)


if __name__ == "__main__":
    main()
