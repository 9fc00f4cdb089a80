"""The shield, for any input (NaN and infinities included): the output is safe, the
shield is idempotent, and a safe bid passes unchanged."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from bidder.shield import Shield
from foundation.config import BatteryConfig
from gateway.messages import Bid, MarketState, Telemetry

BATTERY = BatteryConfig(energy_capacity_mwh=1029, max_discharge_mw=300, max_charge_mw=250,
                        soe_min_mwh=10, initial_soe_mwh=10, charge_efficiency=0.95,
                        discharge_efficiency=0.9)
HOURS = 0.5

any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                      st.floats(-2000, 20000), st.sampled_from([0.0, 300.0, -250.0, 14500.0]))
bids = st.one_of(st.none(), st.builds(lambda p, q: Bid(agent_id="b", interval_id=0,
                                                       price_aud_per_mwh=p, power_mw=q),
                                      any_float, any_float))


def state(cap: float) -> MarketState:
    return MarketState(market_id="m", interval_id=0, interval_end="2018-07-01T00:30:00",
                       interval_hours=HOURS, step_of_day=0, steps_per_day=48,
                       price_forecast_aud_per_mwh=(50.0,), demand_forecast_mw=(1000.0,),
                       last_clearing_price_aud_per_mwh=None, price_cap_aud_per_mwh=cap,
                       price_floor_aud_per_mwh=-1000.0)


def telemetry(soe: float) -> Telemetry:
    return Telemetry(agent_id="b", interval_id=-1, soe_mwh=soe, soe_min_mwh=10,
                     soe_max_mwh=1029, max_discharge_mw=300, max_charge_mw=250)


soes = st.floats(10, 1029)
caps = st.sampled_from([14200.0, 14500.0])


@settings(max_examples=800, deadline=None)
@given(bids, bids, soes, caps)
def test_output_is_always_safe(proposed, supervisor, soe, cap):
    shield = Shield(BATTERY, HOURS)
    d = shield.apply(proposed, supervisor, state(cap), telemetry(soe))
    assert not shield.check(d.bid, state(cap), telemetry(soe)).any
    if d.bid is not None:
        assert math.isfinite(d.bid.price_aud_per_mwh) and math.isfinite(d.bid.power_mw)
        assert -1000.0 <= d.bid.price_aud_per_mwh <= cap
        assert -250.0 - 1e-6 <= d.bid.power_mw <= 300.0 + 1e-6


@settings(max_examples=800, deadline=None)
@given(bids, bids, soes, caps)
def test_idempotent(proposed, supervisor, soe, cap):
    shield = Shield(BATTERY, HOURS)
    once = shield.apply(proposed, supervisor, state(cap), telemetry(soe)).bid
    twice = shield.apply(once, supervisor, state(cap), telemetry(soe))
    assert twice.bid == once and not twice.fired


@settings(max_examples=800, deadline=None)
@given(bids, bids, soes, caps)
def test_safe_bid_passes_unchanged_and_unsafe_falls_back(proposed, supervisor, soe, cap):
    shield = Shield(BATTERY, HOURS)
    st_, tel = state(cap), telemetry(soe)
    d = shield.apply(proposed, supervisor, st_, tel)
    if not shield.check(proposed, st_, tel).any:
        assert d.bid is proposed and d.source == "proposed" and not d.fired
    elif not shield.check(supervisor, st_, tel).any and supervisor is not None:
        assert d.bid is supervisor and d.source == "supervisor"
    else:
        assert d.bid is None and d.source == "none"


def test_violations_are_counted_by_kind_before_the_shield():
    shield = Shield(BATTERY, HOURS)
    st_, tel = state(14500.0), telemetry(20.0)

    def bid(p: float, q: float) -> Bid:
        return Bid(agent_id="b", interval_id=0, price_aud_per_mwh=p, power_mw=q)

    sup = bid(50.0, 0.0)
    d = shield.apply(bid(50.0, 400.0), sup, st_, tel)  # too much power, and empties below min
    assert d.proposed.kinds == ("power_limit", "soe_min") and d.bid is sup
    assert d.proposed.power_excess_mw == 100.0
    assert d.proposed.soe_below_min_mwh == 10.0 + 400 * 0.5 / 0.9 - 20.0
    shield.apply(bid(15000.0, 1.0), sup, st_, tel)
    shield.apply(bid(float("nan"), 1.0), sup, st_, tel)
    shield.apply(bid(50.0, -250.0), sup, st_, telemetry(1000.0))
    assert dict(shield.counts) == {"power_limit": 1, "soe_min": 1, "price_range": 1,
                                   "non_finite": 1, "soe_max": 1}
    # an unsafe supervisor bid gives no bid
    assert shield.apply(bid(50.0, 400.0), bid(50.0, 400.0), st_, tel).bid is None
