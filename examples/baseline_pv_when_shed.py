"""The paper's open point on the baseline's charge controller: when the baseline sheds its
loads (PV plus battery cannot cover fridge and secondary demand), does PV keep charging
the battery? The paper's rule `c = 1 if E_pv > E_hl` (with the house load of the shed,
i.e. zero, loads) says yes, and `hems reproduce` does so; this script also runs the other
reading (no charging while shed) on the Irma week and prints both.

    python examples/baseline_pv_when_shed.py
"""

from __future__ import annotations

from dataclasses import replace

from resilient_hems.config import ScenarioConfig
from resilient_hems.control import baseline
from resilient_hems.studies.scenario import run_scenario

KEYS = ("secondary_not_served_pct", "fridge_violation_h_per_day",
        "fridge_not_served_h_per_day", "food_unsafe_since_usda", "food_unsafe_since_cdc")


def main() -> None:
    shipped = baseline.BaselineController.command

    def no_charge_while_shed(self, obs, forecast):
        cmd = shipped(self, obs, forecast)
        wanted = self.wants_cooling or forecast.secondary_wh[0] > 0
        shed = wanted and cmd.u_fr == 0 and cmd.u_s == 0 and cmd.discharge == 0
        return replace(cmd, charge=0) if shed else cmd

    as_shipped = run_scenario(ScenarioConfig(), "baseline").metrics
    baseline.BaselineController.command = no_charge_while_shed
    try:
        cut = run_scenario(ScenarioConfig(), "baseline").metrics
    finally:
        baseline.BaselineController.command = shipped
    for name, m in (("PV charges while shed (shipped)", as_shipped),
                    ("no charging while shed", cut)):
        print(f"{name}: " + ", ".join(f"{k} = {m[k]}" for k in KEYS))


if __name__ == "__main__":
    main()
