"""The results table of a set of runs, as rows of text: printed by the CLI and written as
``table.md``. The paper's numbers appear beside ours only for the paper's own scenario.
The food columns say "safe", "safe so far" (time above the limit or without power was
still adding up when the run ended), "no" with the local time it first failed, or
"unknown" where a run holds no verdict (never "safe" for want of data): USDA, more than 2 h
in all above 40 degF (4.444 degC); CDC (the paper's rule), 4 h or more in all without
power (``food_safety.py``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from resilient_hems.messages import DEGRADED_SOURCES


def food_verdict(m: Mapping[str, Any], rule: str) -> str:
    """The verdict of ``rule`` (``usda`` or ``cdc``) of a run's metrics in words."""
    safe = m.get(f"food_safe_{rule}")
    if safe is None:
        return "unknown"
    if safe:
        # time still adding up when the run ended: a "safe" verdict is then provisional
        return "safe" + (" so far" if m.get(f"food_{rule}_open_at_end") else "")
    since = str(m.get(f"food_unsafe_since_{rule}") or "")
    return f"no, {since[5:16].replace('T', ' ')}" if since else "no"


def _degraded(m: dict[str, Any]) -> str:
    parts = [f"{src} {m[f'{src}_steps']}" for src in DEGRADED_SOURCES
             if m.get(f"{src}_steps")]
    if m.get("estimated_state_steps"):
        parts.append(f"estimated state {m['estimated_state_steps']}")
    return ", ".join(parts) or "0"


def results_rows(summary: dict[str, dict[str, Any]], paper: dict[str, dict[str, float]] | None
                 ) -> tuple[list[str], list[list[str]]]:
    """(column titles, rows) of the runs in ``summary``; with ``paper`` (the paper's Table I
    by run name) its values and our 8-day reading beside ours."""
    cols = ["run", "fridge violation h/day", "fridge not served h/day",
            "secondary not served %", "food safe (USDA)", "food safe (CDC)",
            "degraded steps", "solve ms p50 / p95"]
    if paper is not None:
        cols[2:2] = ["paper", "over 8 days"]
        cols.insert(6, "paper")
    rows = []
    for name, m in summary.items():
        ref = (paper or {}).get(name, {})
        st = (f"{1e3 * m['solve_time_s_median']:.1f} / {1e3 * m['solve_time_s_p95']:.1f}"
              if m["solve_time_s_max"] else "")
        row = [name, f"{m['fridge_violation_h_per_day']:.4f}",
               f"{m['fridge_not_served_h_per_day']:.3f}", f"{m['secondary_not_served_pct']:.2f}",
               food_verdict(m, "usda"), food_verdict(m, "cdc"), _degraded(m), st]
        if paper is not None:
            pv, ps = ref.get("fridge_violation_h_per_day"), ref.get("secondary_not_served_pct")
            row[2:2] = [f"{pv:.4f}" if pv is not None else "",
                        f"{m['fridge_violation_h_per_day_over_8_days']:.4f}"]
            row.insert(6, f"{ps:.2f}" if ps is not None else "")
        rows.append(row)
    return cols, rows


def spread_cell(e: Mapping[str, Any], col: str, fmt: str = ".2f") -> str:
    """``mean (min–max)`` of a study's summary entry (``col_mean``, ``col_min``,
    ``col_max``), the mean alone where they agree, "–" without one."""
    mean, lo, hi = e[f"{col}_mean"], e[f"{col}_min"], e[f"{col}_max"]
    if mean is None:
        return "–"
    text = format(mean, fmt)
    return text if lo == hi else f"{text} ({format(lo, fmt)}–{format(hi, fmt)})"


def share_cell(e: Mapping[str, Any], col: str) -> str:
    """A food verdict's share of the runs judged safe (``col_mean``), and how many runs had
    no verdict (``col_unknown``: unknown, never safe)."""
    mean, unknown = e[f"{col}_mean"], e[f"{col}_unknown"]
    text = "–" if mean is None else f"{100 * mean:.0f} %"
    return text + (f" ({unknown} unknown)" if unknown else "")


def markdown(cols: list[str], rows: list[list[str]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"
