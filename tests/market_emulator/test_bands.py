"""NEM band bids cleared on hand-computed markets, and the single pair as the one-band
case, bit for bit against :func:`market_emulator.clearing.clear`."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from foundation.bands import N_BANDS, pair_as_bands
from gateway.messages import BandBid
from market_emulator.clearing import clear, clear_bands

CAP, FLOOR = 14_500.0, -1_000.0
# Three other players: 100 MW at $10, 100 MW at $50, 100 MW at $100.
OFFER_P = np.array([10.0, 50.0, 100.0])
OFFER_Q = np.array([100.0, 100.0, 100.0])
PRICES = tuple(float(p) for p in (0, 20, 40, 60, 80, 120, 200, 300, 1000, 5000))
ZERO = (0.0,) * N_BANDS


def bands(gen=ZERO, load=ZERO, max_gen=None, max_load=None, prices=PRICES,
          load_prices=PRICES) -> BandBid:
    return BandBid(trading_day="2018-06-02", generation_price_aud_per_mwh=prices,
                   generation_mw=tuple(gen), max_generation_mw=sum(gen) if max_gen is None else max_gen,
                   load_price_aud_per_mwh=load_prices, load_mw=tuple(load),
                   max_load_mw=sum(load) if max_load is None else max_load)


def band(i: int, mw: float) -> tuple[float, ...]:
    out = list(ZERO)
    out[i] = mw
    return tuple(out)


def run(b: BandBid, demand: float, rule="demand_bid"):
    return clear_bands(OFFER_P, OFFER_Q, demand, bands=b, cap_aud_per_mwh=CAP,
                       floor_aud_per_mwh=FLOOR, load_rule=rule)


def test_generation_bands_join_the_stack():
    # Demand 230 MW. The battery: 20 MW at $0, 30 MW at $60. Stack: 100@10, 20@0 (battery),
    # 100@50, 30@60 (battery), 100@100. 0 + 10 + 50 cover 220; 10 more from the $60 band:
    # price $60, the battery sells 20 + 10 = 30 MW.
    r = run(bands(gen=tuple(np.add(band(0, 20), band(3, 30)))), 230.0)
    assert r.price_aud_per_mwh == 60.0
    assert r.battery_dispatch_mw == pytest.approx(30.0)
    assert r.offer_dispatch_mw.tolist() == [100.0, 100.0, 0.0]


def test_maximum_availability_caps_the_cheapest_bands_first():
    # The same bands, but at most 25 MW: 20 at $0 and 5 at $60. Demand 230: 0+10+50 give
    # 220, the $60 band's 5 MW, then 5 from the $100 offer: price $100, battery 25 MW.
    r = run(bands(gen=tuple(np.add(band(0, 20), band(3, 30))), max_gen=25.0), 230.0)
    assert r.price_aud_per_mwh == 100.0
    assert r.battery_dispatch_mw == pytest.approx(25.0)
    assert r.offer_dispatch_mw.tolist() == [100.0, 100.0, 5.0]


def test_load_bands_are_demand_steps_dearest_first():
    # Demand 150 MW (price $50 without the battery). The battery buys 40 MW at up to $80
    # and 80 MW more at up to $40. With the $80 step: 190 MW, price $50 <= 80: bought.
    # The price is then $50, above the $40 step's: it buys nothing, and the price stays.
    b = bands(load=tuple(np.add(band(4, 40), band(2, 80))))
    r = run(b, 150.0)
    assert r.battery_dispatch_mw == pytest.approx(-40.0)
    assert r.price_aud_per_mwh == 50.0


def test_a_marginal_load_band_sets_the_price():
    # Demand 50 MW ($10). Steps: 30 MW up to $80, 60 MW up to $20. With $80: 80 MW, $10:
    # bought. With the $20 step: 140 MW at $50 > 20: marginal. At or below $20: 100 MW;
    # 50 + 30 taken: it buys 20 MW and sets the price at $20.
    r = run(bands(load=tuple(np.add(band(4, 30), band(1, 60)))), 50.0)
    assert r.battery_dispatch_mw == pytest.approx(-50.0)
    assert r.price_aud_per_mwh == 20.0
    assert r.offer_dispatch_mw.tolist() == [100.0, 0.0, 0.0]


def test_load_bands_under_add_to_demand_are_price_blind():
    # The paper's rule: the 40 + 80 MW are added to the demand (150 + 120 = 270: $100).
    r = run(bands(load=tuple(np.add(band(4, 40), band(2, 80)))), 150.0, rule="add_to_demand")
    assert r.battery_dispatch_mw == pytest.approx(-120.0)
    assert r.price_aud_per_mwh == 100.0


def test_both_sides_under_demand_bid():
    # Generation 50 MW at $120, load 40 MW up to $20. Demand 150: $50 without the battery,
    # load above $20: not bought; generation at $120 not needed: the battery idles.
    b = bands(gen=band(5, 50), load=band(1, 40))
    r = run(b, 150.0)
    assert (r.battery_dispatch_mw, r.price_aud_per_mwh) == (0.0, 50.0)
    # Demand 290: $100; + the $120 band? 290 <= 300 offered below it: not needed.
    assert run(b, 290.0).price_aud_per_mwh == 100.0
    # Demand 320: the others' 300 MW and 20 of the battery's at $120.
    r = run(b, 320.0)
    assert (r.battery_dispatch_mw, r.price_aud_per_mwh) == (pytest.approx(20.0), 120.0)
    # Demand 40: $10 <= $20: the battery buys its 40 MW.
    r = run(b, 40.0)
    assert (r.battery_dispatch_mw, r.price_aud_per_mwh) == (pytest.approx(-40.0), 10.0)


def _same(a, b) -> bool:
    return (math.copysign(1, a.battery_dispatch_mw) == math.copysign(1, b.battery_dispatch_mw)
            and a.price_aud_per_mwh == b.price_aud_per_mwh
            and a.battery_dispatch_mw == b.battery_dispatch_mw
            and a.unserved_mw == b.unserved_mw and a.demand_mw == b.demand_mw
            and np.array_equal(a.offer_dispatch_mw, b.offer_dispatch_mw))


@settings(max_examples=400, deadline=None)
@given(price=st.floats(-1000, 14_000), power=st.floats(-400, 400),
       demand=st.floats(0, 500), rule=st.sampled_from(["add_to_demand", "demand_bid"]),
       stack=st.sampled_from(["three", "paper"]))
def test_the_pair_is_the_one_band_case_bit_for_bit(price, power, demand, rule, stack,
                                                   paper_stack):
    p, q = (OFFER_P, OFFER_Q) if stack == "three" else paper_stack
    pair = clear(p, q, demand, bid_price_aud_per_mwh=price, bid_power_mw=power,
                 cap_aud_per_mwh=CAP, floor_aud_per_mwh=FLOOR, load_rule=rule)
    b = pair_as_bands(price, power, "2018-06-02", floor_aud_per_mwh=FLOOR,
                      cap_aud_per_mwh=CAP)
    banded = clear_bands(p, q, demand, bands=b, cap_aud_per_mwh=CAP, floor_aud_per_mwh=FLOOR,
                         load_rule=rule)
    assert _same(pair, banded), (pair, banded)


@pytest.fixture(scope="module")
def paper_stack(paper_config):
    return (np.array([o.price_aud_per_mwh for o in paper_config.market.offers]),
            np.array([o.power_mw for o in paper_config.market.offers]))


def test_a_trading_day_of_band_bids_in_the_market(paper_config):
    """The in-process market over six intervals of one trading day: the day's bid, the
    same again, a rebid without a reason (refused), with one (cleared), a price change
    (refused), a non-monotone band set (refused). A cleared one-band load bid moves the
    battery exactly as the pair would."""
    import msgspec

    from foundation.bands import trading_day
    from gateway.messages import Bid
    from market_emulator.env import MarketEnv
    from market_emulator.scenario import build_scenario

    env = MarketEnv(build_scenario(paper_config))
    pair_env = MarketEnv(build_scenario(paper_config))
    day = trading_day(str(env.market_state().interval_end))
    cap = env.market_state().price_cap_aud_per_mwh
    prices = tuple(float(p) for p in (0, 20, 40, 60, 80, 120, 200, 300, 1000, 5000))
    day_bid = BandBid(trading_day=day, generation_price_aud_per_mwh=prices,
                      generation_mw=ZERO, max_generation_mw=0.0,
                      load_price_aud_per_mwh=prices, load_mw=band(9, 100.0), max_load_mw=100.0)

    def step(b: BandBid):
        t = env.interval_id
        return env.step_bid(Bid(agent_id="battery", interval_id=t, price_aud_per_mwh=5000.0,
                                power_mw=-100.0, bands=b))

    first = step(day_bid)
    pair = pair_env.step_bid(Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=5000.0,
                                 power_mw=-100.0))
    assert first.rejected is None and _same(first.clearing, pair.clearing)
    assert first.clearing.battery_dispatch_mw == -100.0
    assert first.soe_mwh == pair.soe_mwh == 50.0  # 100 MW for half an hour
    again = step(day_bid)
    assert again.rejected is None and again.clearing.battery_dispatch_mw == -100.0
    more = msgspec.structs.replace(day_bid, load_mw=band(9, 200.0), max_load_mw=200.0)
    refused = step(more)
    assert refused.rejected.startswith("rebid_without_reason")
    assert refused.clearing.battery_dispatch_mw == 0.0 and refused.soe_mwh == 100.0
    rebid = step(msgspec.structs.replace(more, rebid_reason="1415A SOE below plan"))
    assert rebid.rejected is None and rebid.clearing.battery_dispatch_mw == -200.0
    repriced = msgspec.structs.replace(more, load_price_aud_per_mwh=prices[:9] + (6000.0,),
                                       rebid_reason="higher price")
    assert step(repriced).rejected.startswith("band_price_changed")
    messy = msgspec.structs.replace(more, generation_price_aud_per_mwh=(0, 20, 10) + prices[3:])
    assert step(messy).rejected.startswith("band_prices_not_increasing")
    assert env.plant.soe_mwh == 200.0 and cap > 5000


def test_maximum_load_availability_caps_the_dearest_bands_first():
    # Load 40 MW up to $80 and 80 MW up to $40, at most 60 MW: the $80 band keeps its 40,
    # the $40 band 20. Demand 40 MW ($10): 40 + 40 = 80 MW at $10 <= 80: bought; + 20 at
    # $40: 100 MW, still $10 (the $10 offer's 100 MW exactly used up): bought. 60 MW.
    b = bands(load=tuple(np.add(band(4, 40), band(2, 80))), max_load=60.0)
    r = run(b, 40.0)
    assert r.battery_dispatch_mw == pytest.approx(-60.0)
    assert r.price_aud_per_mwh == 10.0
    # Under the paper's rule the same 60 MW are added to the demand.
    assert run(b, 40.0, rule="add_to_demand").battery_dispatch_mw == pytest.approx(-60.0)
