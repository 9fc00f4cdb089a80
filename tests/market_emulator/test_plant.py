from __future__ import annotations

import pytest

from foundation.config import BatteryConfig
from market_emulator.plant import BatteryPlant, InfeasibleDispatchError

SPEC = BatteryConfig(energy_capacity_mwh=100, max_discharge_mw=50, max_charge_mw=40,
                     charge_efficiency=0.9, discharge_efficiency=0.8, initial_soe_mwh=50)


def test_charge_and_discharge_with_efficiencies():
    plant = BatteryPlant.from_config(SPEC, 0.5)
    assert plant.apply(-40) == pytest.approx(50 + 40 * 0.5 * 0.9)   # stores 90 % of 20 MWh
    assert plant.apply(40) == pytest.approx(68 - 40 * 0.5 / 0.8)    # withdraws 25 MWh for 20
    assert plant.apply(0.0) == pytest.approx(43)


@pytest.mark.parametrize(("power", "message"), [
    (50.5, "discharge 50.5 MW exceeds the limit 50"),
    (-41, "charge 41 MW exceeds the limit 40"),
    (float("nan"), "not finite"),
])
def test_power_beyond_limits_is_an_error(power, message):
    plant = BatteryPlant.from_config(SPEC, 0.5)
    with pytest.raises(InfeasibleDispatchError, match=message):
        plant.apply(power)
    assert plant.soe_mwh == 50  # nothing changed


def test_energy_beyond_limits_is_an_error_never_a_clip():
    plant = BatteryPlant.from_config(SPEC, 2.0)
    with pytest.raises(InfeasibleDispatchError, match="below the minimum"):
        plant.apply(30)  # would withdraw 75 MWh from 50
    with pytest.raises(InfeasibleDispatchError, match="above the capacity"):
        plant.apply(-30)  # would store 54 MWh on top of 50
    assert plant.soe_mwh == 50


def test_round_off_at_a_limit_is_absorbed_exactly():
    plant = BatteryPlant.from_config(BatteryConfig(energy_capacity_mwh=1, max_discharge_mw=3,
                                                   max_charge_mw=3, initial_soe_mwh=0.1 + 0.2), 0.1)
    assert plant.apply(3.0) == 0.0  # 0.30000000000000004 - 0.3: within tolerance, set on 0


def test_faithful_accounting_clips_and_counts():
    plant = BatteryPlant.from_config(SPEC, 1.0, clip_soe=True)
    assert plant.apply(50) == 0.0  # would be -12.5 MWh
    assert plant.clip_events == 1 and plant.clipped_mwh == pytest.approx(12.5)
    with pytest.raises(InfeasibleDispatchError):  # power limits still hold
        plant.apply(60)
