"""The reproduction's figures: no legend hides data, the inputs have a title, a run that
never leaves the fridge's band is seen at 0 (issue 18).

The time series are made to fill their axes everywhere (noise over the whole week), so a
legend anywhere inside the plotting area covers some of it, whatever the scenario."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from resilient_hems.config import ScenarioConfig
from resilient_hems.exogenous import build_exogenous
from resilient_hems.report import figures

CFG = ScenarioConfig().updated(simulation={"days": 2.0})


@pytest.fixture
def drawn(monkeypatch) -> list[Figure]:
    """Every figure saved, laid out and drawn as written."""
    saved: list[Figure] = []
    real = figures.save_figure

    def keep(fig: Figure, path) -> None:
        real(fig, path)
        fig.canvas.draw()
        saved.append(fig)

    monkeypatch.setattr(figures, "save_figure", keep)
    return saved


def _series(seed: int = 0, flat_fridge: bool = False) -> pd.DataFrame:
    idx = pd.date_range("2017-09-11", periods=2 * 144, freq="10min")
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0.0, 1.0, len(idx))
    t_fr = np.full(len(idx), 2.0) if flat_fridge else -10.0 + 35.0 * noise
    demand = 300.0 / 6 * rng.uniform(0.0, 1.0, len(idx))
    return pd.DataFrame({"t_fr_c": t_fr, "t_fr_next_c": t_fr,
                         "e_bat_wh": 1000.0 + 4500.0 * rng.uniform(0.0, 1.0, len(idx)),
                         "secondary_demand_wh": demand,
                         "secondary_served_wh": demand * rng.uniform(0.0, 1.0, len(idx))},
                        index=idx)


def _data_points(ax) -> np.ndarray:
    """Display coordinates of every vertex the axes draw: lines, filled areas, patches."""
    pts = [line.get_transform().transform(line.get_xydata()) for line in ax.get_lines()]
    for coll in ax.collections:
        pts += [coll.get_transform().transform(p.vertices) for p in coll.get_paths()]
    pts += [patch.get_verts() for patch in ax.patches]
    pts = [p for p in pts if len(p)]
    return np.concatenate(pts) if pts else np.empty((0, 2))


def _assert_legends_hide_no_data(fig: Figure) -> None:
    legends = 0
    for ax in fig.axes:
        legend = ax.get_legend()
        if legend is None:
            continue
        legends += 1
        box = legend.get_window_extent()
        pts = _data_points(ax)
        inside = ((pts[:, 0] >= box.x0) & (pts[:, 0] <= box.x1)
                  & (pts[:, 1] >= box.y0) & (pts[:, 1] <= box.y1))
        assert not inside.any(), (
            f"the legend of {ax.get_ylabel()!r} covers {int(inside.sum())} data points")
        # and it stands clear of the plotting area itself (the data of another scenario)
        assert not box.overlaps(ax.get_window_extent()), ax.get_ylabel()
    assert legends


def test_fig5_legends_hide_no_data(tmp_path, drawn):
    ts = _series()
    figures.fridge_and_battery(ts, CFG, "mpc: fridge temperature and battery energy",
                               tmp_path / "a.png")
    figures.secondary_served(ts, "mpc: secondary demand and served", tmp_path / "b.png")
    assert len(drawn) == 2
    for fig in drawn:
        _assert_legends_hide_no_data(fig)


def test_inputs_have_a_title_and_the_legend_hides_no_temperature(tmp_path, drawn):
    exo = build_exogenous(CFG)
    figures.inputs(exo, CFG.simulation.step_s, tmp_path / "inputs.png")
    (fig,) = drawn
    titles = [ax.get_title(loc) for ax in fig.axes for loc in ("left", "center", "right")]
    suptitle = fig._suptitle.get_text() if fig._suptitle is not None else ""
    assert any(titles) or suptitle, "inputs.png has no title"
    _assert_legends_hide_no_data(fig)


def test_fig6_a_run_always_in_the_band_is_seen_at_zero(tmp_path, drawn):
    runs = {"baseline": _series(1), "mpc": _series(2, flat_fridge=True)}
    figures.violation_over_time(runs, CFG, tmp_path / "fig6.png")
    (fig,) = drawn
    (ax,) = fig.axes
    _assert_legends_hide_no_data(fig)
    lines = {line.get_label().split()[0]: line for line in ax.get_lines()}
    mpc, base = lines["mpc"], lines["baseline"]
    assert not mpc.get_ydata().any()
    # drawn over the baseline (which also touches 0), and thicker than it
    assert mpc.get_zorder() > base.get_zorder()
    assert mpc.get_linewidth() >= 2 * base.get_linewidth()
    # above the bottom axis line by more than the line's own width, not merged into it
    y0 = mpc.get_transform().transform(mpc.get_xydata())[:, 1].min()
    width_px = mpc.get_linewidth() * fig.dpi / 72.0
    assert y0 - ax.get_window_extent().y0 > 2 * width_px
    assert "always in the band" in mpc.get_label()
