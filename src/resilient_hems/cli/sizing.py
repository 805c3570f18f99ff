"""``hems sizing`` (the paper's fig. 8 study: every size with every controller) and
``hems masters`` (the Masters stand-alone sizing procedure the paper says gave system A)."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Annotated, Any, cast

import typer
from rich import box
from rich.table import Table

from resilient_hems.cli.common import (
    ConfigOpt,
    UserError,
    note_overrides,
    out_console,
    progress_bars,
    user_errors,
)
from resilient_hems.config import load_config

app = typer.Typer()


def _names(text: str, known: list[str], what: str) -> list[str]:
    """A comma list of names, each one of ``known``, none twice (else a UserError)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UserError(f"--{what}: no name given; choose from {', '.join(known)}")
    for n in names:
        if n not in known:
            raise UserError(f"--{what}: {n!r} is not known; choose from {', '.join(known)}")
    if len(set(names)) != len(names):
        raise UserError(f"--{what}: a name is given twice in {text!r}")
    return names


_SHORT = {"fridge not served h/day": "fridge not served h/d",
          "primary resiliency h/day": "primary resiliency h/d",
          "fridge violation h/day": "fridge violation h/d",
          "fast-charge steps": "fast charge steps", "fridge kWh/day": "fridge kWh/d",
          "controller": "control"}
"""Titles that wrap into short words, so that the table fits a 120-column terminal."""


def _one(value: str, known: list[str], what: str) -> str:
    """``value`` if it is one of ``known`` (else a UserError naming them)."""
    if value not in known:
        raise UserError(f"--{what}: {value!r} is not known; choose from {', '.join(known)}")
    return value


def _print(title: str, cols: list[str], rows: list[list[str]]) -> None:
    # each column exactly as wide as its widest value or title word: values never wrap,
    # titles wrap at their spaces (rich would otherwise shrink by title length and cut)
    table = Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False,
                  collapse_padding=True)
    for i, col in enumerate(cols):
        title_col = _SHORT.get(col, col)
        width = max([len(r[i]) for r in rows] + [len(w) for w in title_col.split()])
        table.add_column(title_col, justify="left" if i in (0, 3) else "right", width=width)
    for row in rows:
        table.add_row(*row)
    out_console.print(table)


@app.command("sizing")
def sizing(
    out: Annotated[Path, typer.Option(help="results folder")] = Path("results/sizing"),
    config: ConfigOpt = None,
    workers: Annotated[int, typer.Option(min=1, help="runs in parallel")] = min(
        2, os.cpu_count() or 1
    ),
    sizes: Annotated[str, typer.Option(help="comma list of system sizes")] = "A,B,C,D,E,F",
    controllers: Annotated[
        str, typer.Option(help="comma list of controller variants")] = "baseline,mpc",
) -> None:
    """Every system size (paper Table II) with every controller: fig. 8 and its claim.

    Resiliency against cost (paper fig. 8) and the claim that the baseline needs twice the
    cost."""
    from resilient_hems.control.factory import VARIANTS
    from resilient_hems.studies.sizing import claim_lines, run_sizing, table_rows
    from resilient_hems.systems import PAPER_SIZES

    with user_errors():
        chosen = _names(sizes, list(PAPER_SIZES), "sizes")
        kinds = _names(controllers, list(VARIANTS), "controllers")
        cfg = load_config(config)
        note_overrides(cfg, kinds)
        t0 = time.perf_counter()
        with progress_bars() as bars:
            result = run_sizing(cfg, out, {n: PAPER_SIZES[n] for n in chosen}, kinds,
                                workers=workers, progress=bars)
        sim = cfg.simulation
        cols, rows = table_rows(result["rows"])
        # the terminal gets panels + batteries in one column and no fridge energy (both
        # are in sizing.md and sizing.json): 14 columns do not fit 120 characters
        cols = [cols[0], "panels + batt", *cols[3:-1]]
        rows = [[r[0], f"{r[1]} + {r[2]}", *r[3:-1]] for r in rows]
        _print(f"sizing: {sim.start.isoformat()}, {sim.days:g} days, battery limits read as "
               f"{cfg.battery.rate_basis.value}", cols, rows)
        for line in claim_lines(result["claim"]):
            out_console.print(line, highlight=False)
        out_console.print(f"wrote {out}/ (sizing.json, sizing.md, "
                          f"fig8_resiliency_vs_cost.png, runs/) in "
                          f"{time.perf_counter() - t0:.1f} s")


def _fmt(x: float) -> str:
    return f"{x:.0f}" if float(x).is_integer() else f"{x:.4g}"


@app.command("masters")
def masters(
    config: ConfigOpt = None,
    loads: Annotated[str, typer.Option(
        help="comma list of the design loads: fridge and the secondary loads' names "
        "(default: the fridge, the choice that gives the paper's system A)")] = "fridge",
    insolation: Annotated[str, typer.Option(
        help="year_mean (the paper's average daily insolation) or worst_month")] = "year_mean",
    rounding: Annotated[str, typer.Option(help="up or nearest")] = "up",
    derating: Annotated[float, typer.Option(
        min=0.1, max=1.0, help="panel current derating for dirt, ageing and heat [-]")] = 1.0,
    storage_days: Annotated[float, typer.Option(
        min=0.1, max=30.0, help="days of storage (autonomy) [d]")] = 1.0,
    as_json: Annotated[bool, typer.Option("--json", help="print everything as JSON")] = False,
) -> None:
    """Size panels and batteries by Masters' stand-alone procedure; print every step."""
    from resilient_hems.studies.masters import PAPER_RESULT, InsolationBasis, masters_report

    with user_errors():
        _one(insolation, ["year_mean", "worst_month"], "insolation")
        _one(rounding, ["up", "nearest"], "rounding")
        cfg = load_config(config)
        known = ["fridge", *(s.name for s in cfg.loads.secondary)]
        chosen = _names(loads, known, "loads")
        rep = masters_report(cfg, chosen, cast(InsolationBasis, insolation),
                             rounding=rounding, derating=derating, storage_days=storage_days)
        if as_json:
            sys.stdout.write(json.dumps(rep, indent=2) + "\n")
            return
        _print_masters(rep, PAPER_RESULT)


def _print_masters(rep: dict[str, Any], paper: dict[str, float]) -> None:
    ctx = rep["context"]
    table = Table(title="Masters (2013) stand-alone sizing, step by step")
    for col in ("quantity", "value", "unit", "formula"):
        table.add_column(col, justify="right" if col == "value" else "left")
    for s in rep["steps"]:
        table.add_row(s["quantity"], _fmt(s["value"]), s["unit"], s["formula"])
    out_console.print(table)
    out_console.print(
        f"fridge duty {ctx['fridge_duty']:.4f}: steady state of the fridge model at the mean "
        f"house temperature {ctx['t_house_mean_c']:.2f} degC (simulated period) with the "
        f"fridge at the middle of its band; insolation: {ctx['insolation_basis']} of the "
        f"bundled Gainesville 2017 year (GHI)", highlight=False)
    loads = rep["inputs"]["loads"]
    every = rep["all_loads"]
    out_console.print(
        f"design loads: {', '.join(x['name'] for x in loads)} "
        f"({sum(x['power_w'] * x['hours_per_day'] for x in loads):.0f} Wh/day AC); with "
        f"every load ({', '.join(every['loads'])}: {every['demand_ac_wh_per_day']:.0f} "
        f"Wh/day) the same choices give {every['panels_parallel']} panels in parallel and "
        f"{every['batteries_parallel']} strings of {every['batteries_series']} batteries",
        highlight=False)
    got = ", ".join(f"{k} {_fmt(rep[k])}" for k in paper)
    verdict = "matches" if rep["matches_paper"] else "differs from"
    out_console.print(f"result: {got} ({rep['panels']} panels, {rep['batteries']} batteries, "
                      f"${rep['cost_usd']:.0f}): {verdict} the paper's system A "
                      f"(3 in parallel, 2 batteries in series, 24 V)", highlight=False)
    sens = Table(title="which choices give the paper's result (panels parallel / strings)")
    for col in ("design loads", "AC Wh/day", "insolation", "rounding", "derating",
                "panels", "strings", "paper?"):
        sens.add_column(col)
    for r in rep["sensitivity"]:
        sens.add_row(r["loads"], f"{r['demand_ac_wh_per_day']:.0f}", r["insolation"],
                     r["rounding"], f"{r['derating']:g}", str(r["panels_parallel"]),
                     str(r["batteries_parallel"]), "yes" if r["matches_paper"] else "")
    out_console.print(sens)
