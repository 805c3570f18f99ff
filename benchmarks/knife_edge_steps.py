"""Issue 21, "Knife-edge nights": which decisions lose a night, from the step records that
``knife_edge.py run --timeseries DIR`` wrote (``DIR/LABEL/START.parquet``).

    PYTHONPATH=src python benchmarks/knife_edge_steps.py --ts DIR --label s1 \\
        --compare s2,s4 --resolve 1,2,4 --out steps.json

For every window of ``--label`` in which the fridge was not served (``metrics.fridge_needs``):

* ``k_miss``: its first step not served, and the night's sunrise after it (``k_dawn``: the
  first step from ``k_miss`` on whose PV covers a compressor step).
* The point of no return ``k_last_safe``: the latest step (at or before ``k_miss``) from whose
  recorded state the *plant* (``sim.plant.plant_step``, the run's inputs) still serves the
  fridge through ``k_dawn`` under a fridge-first rule (secondary off, the compressor run
  just before the fridge would end a step above t_hi, and below it only where that is all
  the battery allows, PV charged at the fast rate): the decision taken at ``k_last_safe`` (and
  those after it) lost the night. ``lost_by``: what that step did beyond the rule (a
  secondary step served, a compressor run the rule would not have made, a charge rate), how
  many Wh the night fell short by (``short_wh``: what the rule needs beyond the recorded
  energy at ``k_last_safe + 1``, by bisection), and whether the plan made at that step could see
  ``k_miss`` (``horizon_covers_miss``: ``k_last_safe + N > k_miss``).
* The secondary served in the 24 h before ``k_miss`` [Wh], and in the steps whose horizon
  reached ``k_miss`` and those whose did not.
* The loss model: the recorded commands of ``k_last_safe .. k_miss`` replayed through the
  controller model (``problem.simulate_model``) from the recorded state, against the
  plant's energy at ``k_miss`` [Wh] (0: the model predicted the plant exactly).
* ``--resolve 1,2,4``: the horizon at ``k_last_safe`` (and at the steps of the 24 h before it
  at which a secondary step was served) solved cold with the shipped grid made
  ``dp_grid_scale`` times finer (``DPGrid.finer``): each plan's exact J, its first
  decision, and what it predicts for the night (fridge steps above t_hi with the compressor
  off in the model, i.e. not served; the slack).
* ``--compare s2,s4``: the same window under other labels: served or not, the first step
  where their commands differ from ``--label``'s, secondary served in the 24 h before
  ``k_miss``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.mpc.dp import DEFAULT_GRID, solve_dp
from resilient_hems.control.mpc.problem import HorizonInputs, controller_model, simulate_model
from resilient_hems.messages import Command
from resilient_hems.metrics import fridge_needs
from resilient_hems.models.fridge import next_temperature_c
from resilient_hems.sim.plant import plant_params, plant_step
from resilient_hems.studies.resilience import (
    ResilienceSpec,
    load_weather,
    make_tasks,
    study_base,
    weather_sha256,
)
from resilient_hems.studies.scenario import shared_exogenous
from resilient_hems.systems import PAPER_SIZES


def rescue(p, t0: float, e0: float, pv, th, sec, k0: int, k1: int, fast: float) -> int:
    """Steps k0..k1-1 stepped by the plant from (t0, e0) under the fridge-first rule; the
    number of steps in which the fridge needed power and was not served."""
    t, e, missed = t0, e0, 0
    for k in range(k0, k1):
        t_off = float(next_temperature_c(t, 0, th[k], p.fridge))
        on = int(t_off > p.t_high_c or t > p.t_high_c)
        needed = on or t > p.t_high_c
        r = plant_step(t, e, Command(u_fr=on, u_s=0, charge=1, discharge=1, rate=fast), pv[k],
                       th[k], sec[k], p)
        missed += int(needed and not r.fridge_on)
        t, e = r.t_fr_c, r.e_bat_wh
    return missed


def short_wh(p, t0, e0, pv, th, sec, k0, k1, fast) -> float:
    """Least extra energy at k0 [Wh] with which the rule serves k0..k1-1 (bisection)."""
    if rescue(p, t0, e0, pv, th, sec, k0, k1, fast) == 0:
        return 0.0
    lo, hi = 0.0, 2000.0
    if rescue(p, t0, e0 + hi, pv, th, sec, k0, k1, fast) > 0:
        return float("inf")
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if rescue(p, t0, e0 + mid, pv, th, sec, k0, k1, fast) == 0:
            hi = mid
        else:
            lo = mid
    return hi


def plan_summary(model, inp: HorizonInputs, plan, k0: int, k_miss: int, k_dawn: int
                 ) -> dict[str, Any]:
    """What a plan made at step k0 predicts: J, first decision, secondary served before the
    miss, fridge steps not served in the model (T above t_hi at a step's start, compressor
    off) up to the night's dawn, the slack [degC-steps]."""
    t_start = np.concatenate(([inp.t_fr0_c], plan.t_fr_c[:-1]))
    upto = min(model.n, k_dawn - k0)
    off_warm = (t_start > model.t_hi_c + 1e-9) & (plan.u_fr < 0.5)
    slack = np.maximum(plan.t_fr_c - model.t_hi_c, 0.0)
    sec_before = plan.u_s[:max(0, min(model.n, k_miss - k0))] * inp.secondary_wh[
        :max(0, min(model.n, k_miss - k0))]
    return {"objective": float(plan.objective), "status": str(plan.status),
            "u_fr0": int(plan.u_fr[0]), "u_s0": int(plan.u_s[0]),
            "gamma0": float(plan.gamma[0]),
            "secondary_wh_before_miss": float(np.sum(sec_before)),
            "model_not_served_to_dawn": int(off_warm[:upto].sum()),
            "slack_c_steps_to_dawn": float(slack[:upto].sum()),
            "e_min_to_dawn_wh": float(plan.e_bat_wh[:upto].min()) if upto > 0 else None,
            "solve_s": float(plan.solve_time_s or 0.0)}


def analyse(start: str, ts: pd.DataFrame, cfg: ScenarioConfig, exo, others: dict[str, Any],
            scales: list[int]) -> dict[str, Any] | None:
    p = plant_params(cfg)
    model = controller_model(cfg)
    n = model.n
    _, missed = fridge_needs(ts, cfg.fridge.t_high_c)
    idx = np.flatnonzero(missed)
    if idx.size == 0:
        return None
    k_miss = int(idx[0])
    pv, th, sec = exo.pv_wh, exo.t_house_c, exo.secondary_wh
    need_pv = p.fridge.energy_on_wh / p.eta_inverter
    k_dawn = next((k for k in range(k_miss, len(pv)) if pv[k] >= need_pv), len(pv))
    t = ts["t_fr_c"].to_numpy(float)
    e = ts["e_bat_wh"].to_numpy(float)
    fast = cfg.battery.fast_charge_factor
    safe = [k for k in range(max(0, k_miss - 2 * 144), k_miss + 1)
            if rescue(p, t[k], e[k], pv, th, sec, k, k_dawn, fast) == 0]
    out: dict[str, Any] = {
        "start": start, "k_miss": k_miss, "miss_time": str(ts.index[k_miss]),
        "k_dawn": k_dawn, "n_missed_steps": int(idx.size),
        "missed_times": [str(ts.index[i]) for i in idx[:12]],
        "e_at_miss_wh": float(e[k_miss]), "t_at_miss_c": float(t[k_miss]),
    }
    cmd_s = ts["cmd_u_s"].to_numpy(float)
    served_s = ts["secondary_served_wh"].to_numpy(float)
    day = range(max(0, k_miss - 144), k_miss)
    out["secondary_wh_24h_before_miss"] = float(served_s[list(day)].sum())
    out["secondary_wh_24h_horizon_reached_miss"] = float(
        sum(served_s[k] for k in day if k + n > k_miss))
    out["compare"] = {}
    if not safe:
        out["k_last_safe"] = None
        out["note"] = "no step of the 48 h before the miss could still save the night"
        return out
    k_safe = max(safe)
    out["k_last_safe"] = k_safe
    out["last_safe_time"] = str(ts.index[k_safe])
    out["hours_safe_to_miss"] = (k_miss - k_safe) / 6.0
    out["horizon_covers_miss"] = bool(k_safe + n > k_miss)
    nxt = k_safe + 1
    out["short_wh"] = short_wh(p, t[nxt], e[nxt], pv, th, sec, nxt, k_dawn, fast) if (
        nxt <= k_miss) else 0.0
    t_off = float(next_temperature_c(t[k_safe], 0, th[k_safe], p.fridge))
    rule_on = int(t_off > p.t_high_c or t[k_safe] > p.t_high_c)
    out["lost_by"] = {"time": str(ts.index[k_safe]), "cmd_u_s": int(cmd_s[k_safe]),
                      "secondary_served_wh": float(served_s[k_safe]),
                      "cmd_u_fr": int(ts["cmd_u_fr"].iloc[k_safe]), "rule_u_fr": rule_on,
                      "cmd_rate": float(ts["cmd_rate"].iloc[k_safe]),
                      "t_fr_c": float(t[k_safe]), "e_bat_wh": float(e[k_safe]),
                      "pv_wh": float(pv[k_safe]), "source": str(ts["source"].iloc[k_safe])}
    # secondary served in the 24 h up to the point of no return: did those plans see the miss?
    before = range(max(0, k_safe - 143), k_safe + 1)
    out["secondary_wh_24h_to_last_safe"] = float(served_s[list(before)].sum())
    out["secondary_wh_24h_to_last_safe_seeing_miss"] = float(
        sum(served_s[k] for k in before if k + n > k_miss))
    # the loss model: the commands replayed through the controller model
    u_fr = ts["cmd_u_fr"].to_numpy(float)[k_safe:k_miss]
    u_s = ts["plant_secondary_on"].to_numpy(float)[k_safe:k_miss]
    fr_on = ts["plant_fridge_on"].to_numpy(float)[k_safe:k_miss]
    rate = ts["cmd_rate"].to_numpy(float)[k_safe:k_miss]
    if len(u_fr):
        inp = HorizonInputs(float(t[k_safe]), float(e[k_safe]), pv[k_safe:k_miss],
                            th[k_safe:k_miss], sec[k_safe:k_miss])
        m = replace(model, n=len(u_fr))
        _, tm, em, _ = simulate_model(m, inp, fr_on, u_s, rate > 1.0)
        out["model_minus_plant_e_at_miss_wh"] = float(em[-1] - e[k_miss])
        out["model_minus_plant_t_at_miss_c"] = float(tm[-1] - t[k_miss])
    # the plans at the point of no return (and at the secondary steps served before it)
    if scales:
        steps = sorted({k_safe, *[k for k in before if served_s[k] > 0][-3:]})
        plans = {}
        for k in steps:
            inp = HorizonInputs(float(ts["measured_t_fr_c"].iloc[k]),
                                float(ts["measured_e_bat_wh"].iloc[k]), pv[k:k + n],
                                th[k:k + n], sec[k:k + n])
            plans[str(ts.index[k])] = {
                f"x{s}": plan_summary(model, inp, solve_dp(model, inp, DEFAULT_GRID.finer(s)),
                                      k, k_miss, k_dawn) for s in scales}
        out["plans"] = plans
    # other labels
    comp = {}
    for lab, ots in others.items():
        if ots is None:
            comp[lab] = None
            continue
        _, om = fridge_needs(ots, cfg.fridge.t_high_c)
        diff = np.flatnonzero((ots["cmd_u_fr"].to_numpy() != ts["cmd_u_fr"].to_numpy())
                              | (ots["cmd_u_s"].to_numpy() != ts["cmd_u_s"].to_numpy()))
        o_served = ots["secondary_served_wh"].to_numpy(float)
        comp[lab] = {"served": bool(om.sum() == 0), "missed_steps": int(om.sum()),
                     "first_miss": str(ots.index[np.flatnonzero(om)[0]]) if om.any() else None,
                     "first_command_difference": str(ots.index[diff[0]]) if diff.size else None,
                     "secondary_wh_24h_before_miss": float(o_served[list(day)].sum()),
                     "secondary_wh_week": float(o_served.sum()),
                     "e_at_miss_wh": float(ots["e_bat_wh"].iloc[k_miss])}
    out["secondary_wh_week"] = float(served_s.sum())
    out["compare"] = comp
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ts", type=Path, required=True)
    ap.add_argument("--label", default="s1")
    ap.add_argument("--compare", default="")
    ap.add_argument("--resolve", default="", help="grid scales to re-solve with, e.g. 1,2,4")
    ap.add_argument("--windows", default="", help="ISO dates of starts (default: all)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    base = ScenarioConfig()
    spec = ResilienceSpec(base=base, sizes=(PAPER_SIZES["A"],), controllers=("mpc",),
                          every_days=7)
    weather = load_weather(study_base(base))
    tasks = {t.start[:10]: t for t in make_tasks(spec, base, weather, weather_sha256(weather))}
    scales = [int(s) for s in args.resolve.split(",") if s]
    labels = [s for s in args.compare.split(",") if s]
    wanted = {w for w in args.windows.split(",") if w}
    rows = []
    for f in sorted((args.ts / args.label).glob("*.parquet")):
        day = f.stem
        if wanted and day not in wanted:
            continue
        ts = pd.read_parquet(f)
        cfg = tasks[day].scenario.config
        exo = shared_exogenous(cfg, weather)
        others = {lab: (pd.read_parquet(args.ts / lab / f.name)
                        if (args.ts / lab / f.name).exists() else None) for lab in labels}
        row = analyse(tasks[day].start, ts, cfg, exo, others, scales)
        if row is None:
            continue
        rows.append(row)
        ls = row.get("lost_by", {})
        print(f"{day}: miss {row['miss_time'][5:16]} ({row['n_missed_steps']} steps), last safe "
              f"{row.get('last_safe_time', '-')[5:16]} ({row.get('hours_safe_to_miss', 0):.1f} h "
              f"before; sees miss: {row.get('horizon_covers_miss')}), short "
              f"{row.get('short_wh', float('nan')):.1f} Wh, lost by u_s={ls.get('cmd_u_s')} "
              f"u_fr={ls.get('cmd_u_fr')}/{ls.get('rule_u_fr')}; model-plant "
              f"{row.get('model_minus_plant_e_at_miss_wh', float('nan')):.2f} Wh; "
              + "; ".join(f"{lab}: {'served' if c and c['served'] else 'not'}"
                          for lab, c in row["compare"].items()), flush=True)
        args.out.write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
