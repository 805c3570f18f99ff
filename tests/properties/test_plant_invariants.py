"""Plant invariants under arbitrary commands and inputs (hypothesis)."""

from hypothesis import given, settings
from hypothesis import strategies as st
from pytest import approx

from resilient_hems.config import ScenarioConfig, Shortfall
from resilient_hems.messages import Command
from resilient_hems.models.battery import discharge_wh
from resilient_hems.sim.plant import plant_params, plant_step

TOL = 1e-9

commands = st.builds(
    Command,
    u_fr=st.integers(0, 1),
    u_s=st.integers(0, 1),
    charge=st.integers(0, 1),
    rate=st.sampled_from([1.0, 2.0]),
    discharge=st.integers(0, 1),
)


@settings(max_examples=400, deadline=None)
@given(
    cmd=commands,
    e_bat=st.floats(1080.0, 5400.0),
    t_fr=st.floats(-5.0, 30.0),
    pv=st.floats(0.0, 400.0),
    t_house=st.floats(15.0, 40.0),
    secondary=st.sampled_from([0.0, 8.0, 43.33, 51.33, 120.0]),
    rule=st.sampled_from(list(Shortfall)),
    basis=st.sampled_from(["power_w", "energy_per_step_wh"]),
)
def test_plant_step_invariants(cmd, e_bat, t_fr, pv, t_house, secondary, rule, basis):
    cfg = ScenarioConfig().updated(simulation={"shortfall": rule}, battery={"rate_basis": basis})
    p = plant_params(cfg)
    r = plant_step(t_fr, e_bat, cmd, pv, t_house, secondary, p)
    # battery stays in its bounds
    assert p.battery.e_lo_wh - TOL <= r.e_bat_wh <= p.battery.e_hi_wh + TOL
    # charge/discharge within their limits, never both
    assert 0.0 <= r.charge_wh <= cmd.rate * p.battery.charge_limit_wh + TOL
    assert 0.0 <= r.discharge_wh <= p.battery.discharge_limit_wh + TOL
    assert r.charge_wh == 0.0 or r.discharge_wh == 0.0
    if not cmd.charge and not r.shortfall:
        assert r.charge_wh == 0.0
    # energy balance: PV used + discharge = house load + charge; PV used + spilled = PV
    assert r.pv_used_wh + r.discharge_wh == approx(r.house_load_wh + r.charge_wh, abs=1e-7)
    assert r.pv_used_wh + r.pv_spilled_wh == approx(pv, abs=1e-9)
    assert r.pv_spilled_wh >= -TOL
    # the load is the served loads over the inverter efficiency
    served = r.fridge_on * p.fridge.energy_on_wh + r.secondary_on * secondary
    assert r.house_load_wh == approx(served / p.eta_inverter, abs=1e-9)
    # nothing is served that was not commanded
    assert r.fridge_on <= cmd.u_fr and r.secondary_on <= cmd.u_s
    # the battery moves by exactly eta_c charge - discharge / eta_dc
    assert r.e_bat_wh - e_bat == approx(
        p.battery.eta_charge * r.charge_wh - r.discharge_wh / p.battery.eta_discharge, abs=1e-9
    )
    if rule is Shortfall.BROWNOUT and r.shortfall:
        assert r.fridge_on == 0 and r.secondary_on == 0
    # the fridge could have had power: the bus up and the energy for it alone there,
    # whatever was commanded; a powered fridge always could
    b = p.battery
    there = pv + discharge_wh(float("inf"), e_bat, b.e_lo_wh, b.discharge_limit_wh,
                              b.eta_discharge)
    bus_down = rule is Shortfall.BROWNOUT and r.shortfall
    fits = p.fridge.energy_on_wh / p.eta_inverter <= there + 1e-9
    assert r.fridge_power_available == int(fits and not bus_down)
    assert r.fridge_on <= r.fridge_power_available


def test_brownout_versus_shedding_by_hand():
    # battery at E_lo + 30 Wh: 0.9 * 30 = 27 Wh available; fridge alone needs 41.67/0.9 = 46.3
    # with 25 Wh of PV: 52 Wh available -> fridge alone is covered, fridge + 51.33 secondary
    # (103.3 Wh) is not
    for rule, expected in ((Shortfall.BROWNOUT, (0, 0)), (Shortfall.SHED_SECONDARY, (1, 0))):
        p = plant_params(ScenarioConfig().updated(simulation={"shortfall": rule}))
        r = plant_step(4.5, 1110.0, Command(u_fr=1, u_s=1), 25.0, 29.0, 51.33, p)
        assert (r.fridge_on, r.secondary_on) == expected
        assert r.shortfall == 1


def test_fridge_power_available_by_hand():
    # the fridge alone needs 41.67 / 0.9 = 46.3 Wh at the inverter's input
    for rule in Shortfall:
        p = plant_params(ScenarioConfig().updated(simulation={"shortfall": rule}))
        e_lo = p.battery.e_lo_wh
        # a battery at its floor and no PV: no energy, commanded or not (a cold fridge too)
        for u_fr in (0, 1):
            r = plant_step(1.0, e_lo, Command(u_fr=u_fr, u_s=0), 0.0, 29.0, 51.33, p)
            assert (r.fridge_on, r.fridge_power_available) == (0, 0)
        # a full battery, the fridge left idle: the energy was there
        r = plant_step(1.0, p.battery.e_hi_wh, Command(u_fr=0, u_s=1), 0.0, 29.0, 51.33, p)
        assert (r.fridge_on, r.shortfall, r.fridge_power_available) == (0, 0, 1)
        # 52 Wh there: the fridge alone fits, with the secondary (103.3 Wh) it does not; a
        # brown-out takes the bus down (no power), shedding keeps the fridge
        r = plant_step(4.5, e_lo + 30.0, Command(u_fr=1, u_s=1), 25.0, 29.0, 51.33, p)
        assert r.fridge_power_available == int(rule is Shortfall.SHED_SECONDARY)
        # 27 Wh there: not enough for the fridge alone, shed in the shortfall
        r = plant_step(4.5, e_lo + 30.0, Command(u_fr=1, u_s=0), 0.0, 29.0, 51.33, p)
        assert (r.shortfall, r.fridge_on, r.fridge_power_available) == (1, 0, 0)
