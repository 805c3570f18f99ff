"""The sizing study's figure (the paper's fig. 8, extended): resiliency against system cost,
one line per controller, with the fridge's temperature violation and the secondary
service beside it. Drawn from the rows of ``sizing.json``.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from resilient_hems.results import write_atomic

_PANELS = (
    ("fridge_not_served_h_per_day", "fridge not served [h/day]",
     "primary resiliency (paper fig. 8)"),
    ("fridge_violation_h_per_day", "fridge outside 0-4 °C [h/day]", "temperature violation"),
    ("secondary_not_served_pct", "secondary not served [% of demand steps]",
     "lights and fans"),
)


def resiliency_vs_cost(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Three panels against system cost [USD], one line per controller, each point labelled
    with its size: fridge not served [h/day] (with the primary resiliency, 24 h minus it,
    on the right axis), fridge temperature violation [h/day], secondary not served [%].
    Written atomically to ``path`` (PNG)."""
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for ax, (key, label, title) in zip(axes, _PANELS, strict=True):
        for name in controllers:
            mine = sorted((r for r in rows if r["controller"] == name),
                          key=lambda r: r["cost_usd"])
            x = [r["cost_usd"] for r in mine]
            y = [r[key] for r in mine]
            ax.plot(x, y, marker="o", label=name)
            for r, xi, yi in zip(mine, x, y, strict=True):
                ax.annotate(r["size"], (xi, yi), textcoords="offset points", xytext=(4, 4),
                            fontsize=8)
        ax.set_xlabel("system cost [USD]")
        ax.set_ylabel(label)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
        ax.legend()
    # the paper's measure is the served time; the same line read on a 24-minus axis
    right = axes[0].secondary_yaxis("right", functions=(lambda h: 24 - h, lambda h: 24 - h))
    right.set_ylabel("fridge served [h/day]")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buf.getvalue())
