"""The bidder core: what goes out, and what it says about how it was made."""

from __future__ import annotations

import math
from dataclasses import dataclass

from bidder.agent import BidderCore
from bidder.controller import ControllerOutput
from bidder.shield import Shield
from foundation.config import BatteryConfig
from gateway.messages import Bid, MarketState, Telemetry

BATTERY = BatteryConfig(energy_capacity_mwh=100, max_discharge_mw=50, max_charge_mw=50,
                        initial_soe_mwh=50)
STATE = MarketState(market_id="m", interval_id=7, interval_end="2018-06-02T04:00:00",
                    interval_hours=0.5, step_of_day=7, steps_per_day=48,
                    price_forecast_aud_per_mwh=(60.0,), demand_forecast_mw=(1000.0,),
                    last_clearing_price_aud_per_mwh=55.0, price_cap_aud_per_mwh=14200.0,
                    price_floor_aud_per_mwh=-1000.0, epoch="e9")
TEL = Telemetry(agent_id="battery", interval_id=6, soe_mwh=50.0, soe_min_mwh=0.0,
                soe_max_mwh=100.0, max_discharge_mw=50.0, max_charge_mw=50.0, epoch="e9")


@dataclass
class Fixed:
    """A controller that proposes a given bid over a given supervisor bid."""

    proposed: Bid | None
    supervisor: Bid | None
    name: str = "fixed"

    def decide(self, state, telemetry) -> ControllerOutput:
        return ControllerOutput(self.proposed, self.supervisor)


def bid(mw: float, price: float = 60.0) -> Bid:
    return Bid(agent_id="x", interval_id=0, price_aud_per_mwh=price, power_mw=mw)


def core(proposed, supervisor) -> BidderCore:
    return BidderCore(Fixed(proposed, supervisor), Shield(BATTERY, 0.5), "battery")


def test_a_safe_bid_goes_out_stamped_with_interval_epoch_and_sequence() -> None:
    out = core(bid(20.0), bid(10.0)).act(STATE, TEL, sequence=7001)
    assert (out.agent_id, out.interval_id, out.epoch, out.sequence) == ("battery", 7, "e9", 7001)
    assert out.power_mw == 20.0 and not out.abstain
    assert out.info.supervisor_bid_power_mw == 10.0 and not out.info.shield_fired


def test_an_unsafe_proposal_is_replaced_and_reported() -> None:
    out = core(bid(math.nan), bid(-10.0)).act(STATE, TEL)
    assert out.power_mw == -10.0
    assert out.info.shield_fired and out.info.violations_before_shield == ("non_finite",)


def test_nothing_safe_means_an_explicit_abstention() -> None:
    out = core(bid(500.0), bid(-500.0)).act(STATE, TEL)
    assert out.abstain and out.power_mw == 0.0
    assert out.info.violations_before_shield == ("power_limit", "soe_min")  # 250 MWh > 50
    failed = core(None, None).act(STATE, TEL)
    assert failed.abstain and failed.info.controller_failed and not failed.info.shield_fired
