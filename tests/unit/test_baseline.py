"""The baseline's charge rule in a step where it sheds every load (REPRODUCTION.md,
interpretation 12): the paper's rule as printed charges from PV, the named variant
``baseline_no_charge_when_shed`` does not."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from resilient_hems.config import ScenarioConfig
from resilient_hems.control.baseline import BaselineController
from resilient_hems.control.factory import make_controller, resolve
from resilient_hems.control.mpc.problem import controller_model
from resilient_hems.messages import Forecast, Observation

MODEL = controller_model(ScenarioConfig())


def _shed_step(charges_when_shed: bool):
    """A warm fridge, 5 Wh of PV and a battery at its floor: the compressor and 100 Wh of
    lights cannot be covered, so every load is shed."""
    ctrl = BaselineController(MODEL, charges_when_shed=charges_when_shed)
    obs = Observation(time=pd.Timestamp("2017-09-11 12:00", tz="-05:00"), t_fr_c=6.0,
                      e_bat_wh=MODEL.battery.e_lo_wh)
    one = np.ones(144)
    fc = Forecast(pv_wh=5.0 * one, t_house_c=30.0 * one, secondary_wh=100.0 * one)
    return ctrl.decide(obs, fc).command


@pytest.mark.parametrize(("charges", "want"), [(True, 1), (False, 0)])
def test_a_shed_step_charges_from_pv_only_by_the_papers_rule(charges, want):
    cmd = _shed_step(charges)
    assert (cmd.u_fr, cmd.u_s, cmd.discharge) == (0, 0, 0)  # shed: nothing is served
    assert cmd.charge == want


def test_the_named_variant_sets_the_rule_and_the_default_keeps_the_papers():
    day = ScenarioConfig().updated(simulation={"days": 1.0})
    shipped = make_controller(resolve(day, "baseline")).inner
    other = make_controller(resolve(day, "baseline_no_charge_when_shed")).inner
    assert shipped.charges_when_shed is True
    assert other.charges_when_shed is False
