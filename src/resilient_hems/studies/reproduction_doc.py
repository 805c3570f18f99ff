"""The tables of REPRODUCTION.md, rendered from the files the studies write, so that no
number in the document is typed by hand.

Each generated table sits between two markers naming it and the command whose output it
is rendered from::

    <!-- generated: reproduce (hems reproduce) -->
    | run | ... |
    <!-- end generated: reproduce -->

:func:`render_blocks` renders every table it has the study output for;
:func:`replace_blocks` puts them into the document's text; :func:`read_blocks` reads them
back, which is what the test comparing the committed document with a fresh run uses.
``scripts/reproduction_tables.py`` runs the cheap studies and rewrites the document.

Columns that measure the machine (solve times, wall time) are left out: the document
holds what a rerun on another machine reproduces exactly.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from resilient_hems.control.factory import VARIANTS
from resilient_hems.report.tables import (
    food_verdict,
    markdown,
    results_rows,
    share_cell,
    spread_cell,
)
from resilient_hems.studies.sizing import table_rows

BLOCK = re.compile(
    r"<!-- generated: (?P<name>[a-z_]+) \((?P<command>[^)]*)\) -->\n"
    r"(?P<body>.*?)"
    r"<!-- end generated: (?P=name) -->",
    re.S,
)
"""A generated block of the document: its name, the command and the rendered table."""


class DocumentError(ValueError):
    """The document's generated blocks do not match what is being written into them."""


def read_blocks(text: str) -> dict[str, str]:
    """The body of every generated block of ``text``, by name."""
    return {m["name"]: m["body"] for m in BLOCK.finditer(text)}


def replace_blocks(text: str, blocks: Mapping[str, str]) -> str:
    """``text`` with the body of each block named in ``blocks`` replaced; a name the
    document has no block for is an error (a table would silently go unwritten)."""
    missing = set(blocks) - set(read_blocks(text))
    if missing:
        raise DocumentError(f"the document has no generated block named {sorted(missing)}")

    def body(m: re.Match[str]) -> str:
        new = blocks.get(m["name"], m["body"])
        return (f"<!-- generated: {m['name']} ({m['command']}) -->\n{new}"
                f"<!-- end generated: {m['name']} -->")

    return BLOCK.sub(body, text)


def _without(cols: Sequence[str], rows: Sequence[Sequence[str]], drop: Callable[[str], bool]
             ) -> str:
    """The Markdown table without the columns whose title ``drop`` picks (titles repeat:
    "paper" stands beside two of ours, so columns are kept by position)."""
    keep = [i for i, c in enumerate(cols) if not drop(c)]
    return markdown([cols[i] for i in keep], [[r[i] for i in keep] for r in rows])


def _labelled(name: str) -> str:
    """A run's name with its variant's description, as the document's rows read."""
    v = VARIANTS.get(name)
    return f"{name}: {v.description}" if v is not None and v.description else name


def reproduce_table(summary: Mapping[str, Any]) -> str:
    """The paper's Table I beside ours, from ``hems reproduce``'s ``summary.json``."""
    runs = {k: v for k, v in summary.items() if k != "paper"}
    cols, rows = results_rows(runs, summary.get("paper"))
    rows = [[_labelled(r[0]), *r[1:]] for r in rows]
    return _without(cols, rows, lambda c: c.startswith("solve ms"))


def food_table(summary: Mapping[str, Any]) -> str:
    """Each run's food verdicts with the hours behind them (in all, and the longest
    spell), from ``hems reproduce``'s ``summary.json``."""
    cols = ["run", "above 40 °F: in all / longest spell", "USDA rule",
            "without power: in all / longest spell", "CDC rule", "fridge temperature"]
    rows = [[name, f"{m['food_total_above_usda_h']:.2f} h / {m['food_longest_above_usda_h']:.2f} h",
             food_verdict(m, "usda"),
             f"{m['food_total_without_power_h']:.2f} h / {m['food_longest_without_power_h']:.2f} h",
             food_verdict(m, "cdc"), str(m.get("food_temperature_source", "unknown"))]
            for name, m in summary.items() if name != "paper"]
    return markdown(cols, rows)


SIZING_CONTROLLERS = ("baseline", "mpc", "baseline_no_charge_when_shed")
"""The controllers of the document's sizing run: the study's two and the other reading of
the baseline's charge rule (interpretation 12)."""


def sizing_table(sizing: Mapping[str, Any]) -> str:
    """The sizing study's table (baseline and MPC), from ``hems sizing``'s
    ``sizing.json``."""
    cols, rows = table_rows([r for r in sizing["rows"] if r["controller"] in ("baseline", "mpc")])
    return markdown(cols, rows)


def shed_charging_table(sizing: Mapping[str, Any]) -> str:
    """Interpretation 12 on every size: the baseline as printed against the baseline that
    does not charge from PV while it sheds every load, from the same ``sizing.json``."""
    cols = ["size", "baseline", "fridge not served h/day", "fridge violation h/day",
            "secondary not served %"]
    names = {"baseline": "charges when shed (the paper's rule)",
             "baseline_no_charge_when_shed": "no charging when shed"}
    rows = [[r["size"], names[r["controller"]], f"{r['fridge_not_served_h_per_day']:.3f}",
             f"{r['fridge_violation_h_per_day']:.4f}", f"{r['secondary_not_served_pct']:.2f}"]
            for r in sizing["rows"] if r["controller"] in names]
    return markdown(cols, rows)


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def _triple(e: Mapping[str, Any], col: str, stats: Sequence[str], fmt: str) -> str:
    if e.get("worst") is None:
        return "–"
    return " / ".join(format(e[f"{col}_{s}"], fmt) for s in stats)


def resilience_table(summary: Mapping[str, Any]) -> str:
    """The per-size table of the year of outages, from ``hems resilience``'s
    ``summary.json``."""
    cols = ["size", "cost $", "controller", "windows served throughout",
            f"within {summary['study']['tolerance_h']:g} h/day", "food safe (USDA / CDC)",
            "not served h/day p50 / p90 / max", "violation h/day p90 / max",
            "secondary not served % p50 / max"]
    rows = [[e["size"], f"{e['cost_usd']:.0f}", e["controller"], _pct(e["fridge_ok"]),
             _pct(e["fridge_ok_tol"]), f"{_pct(e['food_ok_usda'])} / {_pct(e['food_ok_cdc'])}",
             _triple(e, "fridge_not_served_h_per_day", ("median", "p90", "max"), ".2f"),
             _triple(e, "fridge_violation_h_per_day", ("p90", "max"), ".2f"),
             _triple(e, "secondary_not_served_pct", ("median", "max"), ".0f")]
            for e in summary["sizes"]]
    study = summary["study"]
    caption = (f"{study['windows']} outages of {study['days']:g} days, one starting every "
               f"{study['every_days']} days from {study['first_start'][:10]}:\n\n")
    return caption + markdown(cols, rows)


def forecast_error_table(results: Mapping[str, Any]) -> str:
    """The study's summary, from ``hems study forecast-error``'s ``forecast_error.json``:
    mean (min–max) over seeds and windows."""
    cols = ["window", "forecaster", "error %", "measured error %", "controller",
            "violation h/day", "not served h/day", "secondary not served %",
            "food safe USDA", "food safe CDC"]
    rows = [[e["window"], e["forecaster"],
             "–" if e["error_pct"] is None else f"{e['error_pct']:g}",
             spread_cell(e, "pv_error_measured_pct", ".0f"), e["controller"],
             spread_cell(e, "fridge_violation_h_per_day", ".2f"),
             spread_cell(e, "fridge_not_served_h_per_day", ".2f"),
             spread_cell(e, "secondary_not_served_pct", ".1f"),
             share_cell(e, "food_safe_usda"), share_cell(e, "food_safe_cdc")]
            for e in results["summary"]]
    study = results["study"]
    irma, *year = study["windows"]
    caption = (f"{study['tasks']} runs: the Irma window ({irma['start'][:10]}, "
               f"{irma['days']:g} d)" + (f" and {len(year)} windows of {year[0]['days']:g} d "
                                         f"from every {study['year_every_days']}th day of "
                                         "2017" if year else "")
               + "; mean (min–max) over the seeds and windows:\n\n")
    return caption + markdown(cols, rows)


def sensing_table(results: Mapping[str, Any]) -> str:
    """The study's table, from ``hems study sensing``'s ``sensing.json``."""
    from resilient_hems.studies.sensing import TABLE_COLUMNS, table_rows

    study = results["study"]
    caption = (f"{study['days']:g} days from {study['start'][:10]}, seeds "
               f"{', '.join(map(str, study['seeds']))}; mean (min–max) over the seeds:\n\n")
    return caption + markdown(list(TABLE_COLUMNS), table_rows(results["summary"]))


def render_blocks(reproduce: Mapping[str, Any] | None = None,
                  sizing: Mapping[str, Any] | None = None,
                  resilience: Mapping[str, Any] | None = None,
                  forecast_error: Mapping[str, Any] | None = None,
                  sensing: Mapping[str, Any] | None = None) -> dict[str, str]:
    """The body of every block whose study output is given (the ``summary.json`` of
    ``hems reproduce`` and of ``hems resilience``, the ``sizing.json`` of ``hems sizing
    --controllers`` with :data:`SIZING_CONTROLLERS`, ``forecast_error.json`` and
    ``sensing.json`` of ``hems study``)."""
    blocks = {}
    if reproduce is not None:
        blocks["reproduce"] = reproduce_table(reproduce)
        blocks["food"] = food_table(reproduce)
    if sizing is not None:
        blocks["sizing"] = sizing_table(sizing)
        blocks["shed_charging"] = shed_charging_table(sizing)
    if resilience is not None:
        blocks["resilience"] = resilience_table(resilience)
    if forecast_error is not None:
        blocks["forecast_error"] = forecast_error_table(forecast_error)
    if sensing is not None:
        blocks["sensing"] = sensing_table(sensing)
    return blocks
