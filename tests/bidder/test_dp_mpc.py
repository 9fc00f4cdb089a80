"""How the exact MPC prices its offer, by hand: ``step`` a cent from the predicted price,
``value`` at the value of the energy the quantity moves (by the plan's own V1)."""

from __future__ import annotations

import numpy as np
import pytest

from bidder.dp_mpc import DPMPCController
from bidder.response import KnownStack
from foundation.config import BatteryConfig
from gateway.messages import MarketState, Telemetry

# A flat stack: 1,000 MW at $50, then 1,000 MW at $100. Demand 500 MW clears at $50 and
# 1,500 MW at $100, with or without the battery's 100 MW.
STACK = KnownStack(np.array([50.0, 100.0]), np.array([1_000.0, 1_000.0]))
BATTERY = BatteryConfig(energy_capacity_mwh=100.0, soe_min_mwh=0.0, max_discharge_mw=100.0,
                        max_charge_mw=100.0, charge_efficiency=1.0, discharge_efficiency=1.0,
                        initial_soe_mwh=0.0)


def _state(demand: list[float]) -> MarketState:
    return MarketState(market_id="m", interval_id=0, interval_end="2018-06-02T00:30:00",
                       interval_hours=0.5, step_of_day=0, steps_per_day=48,
                       price_forecast_aud_per_mwh=tuple(50.0 if d < 1_000 else 100.0
                                                        for d in demand),
                       demand_forecast_mw=tuple(demand), last_clearing_price_aud_per_mwh=None,
                       price_cap_aud_per_mwh=14_200.0, price_floor_aud_per_mwh=-1_000.0)


def _tel(soe: float) -> Telemetry:
    return Telemetry(agent_id="battery", interval_id=-1, soe_mwh=soe, soe_min_mwh=0.0,
                     soe_max_mwh=100.0, max_discharge_mw=100.0, max_charge_mw=100.0)


@pytest.mark.parametrize("pricing, buy_at, sell_at", [("step", 50.01, 99.99),
                                                      ("value", 100.0, 50.0)])
def test_offer_prices_by_hand(pricing, buy_at, sell_at):
    ctrl = DPMPCController(BATTERY, 0.5, 0.5, STACK, offer_pricing=pricing)
    # $50 now, $100 next: buy 100 MW (50 MWh). Each MWh is worth $100 next interval, so
    # the value offer buys at any price up to $100; the step offer only up to $50.01.
    bid, plan = ctrl.supervise(_state([500.0, 1_500.0]), _tel(0.0))
    assert bid.power_mw == -100.0
    assert bid.price_aud_per_mwh == pytest.approx(buy_at, abs=1e-6)
    # $100 now, $50 next, 50 MWh stored: sell 100 MW now. Kept, each MWh would fetch $50:
    # the value offer sells at any price from $50; the step offer only from $99.99.
    bid, plan = ctrl.supervise(_state([1_500.0, 500.0]), _tel(50.0))
    assert bid.power_mw == 100.0
    assert bid.price_aud_per_mwh == pytest.approx(sell_at, abs=1e-6)


def test_error_scenarios_of_a_perfect_forecast_on_the_known_market_are_the_point_run():
    """The price the bidder calls realised is the clearing price less its own modelled
    impact: on the market it knows exactly, with a perfect forecast, every past error is 0,
    every scenario is the forecast, and the run is the point run bit for bit. With a
    forecast that misses, the scenarios differ and so does the run."""
    from datetime import datetime

    import msgspec

    from foundation.config import load_config
    from pricemaker.simulate import simulate
    from tests.conftest import REPO

    cfg = load_config(REPO / "configs" / "history.yaml")
    cfg = msgspec.structs.replace(cfg, data=msgspec.structs.replace(cfg.data,
                                                                    end=datetime(2018, 6, 5)))

    def run(forecast: str, uncertainty: str):
        c = msgspec.structs.replace(cfg, mpc=msgspec.structs.replace(
            cfg.mpc, forecast=forecast, uncertainty=uncertainty, scenario_days=1))
        r = simulate(c, "mpc_dp_known", None, figures=False)
        return [(x.bid_power_mw, x.revenue_aud) for x in r.records], r.controller

    point, _ = run("no_battery_clearing_price", "none")
    scenarios, ctl = run("no_battery_clearing_price", "error_scenarios")
    assert ctl.last_paths is not None and ctl.last_paths.shape == (1, 48)
    assert scenarios == point
    missed, _ = run("seasonal_day", "none")
    missed_scenarios, ctl = run("seasonal_day", "error_scenarios")
    assert missed_scenarios != missed
