"""Uniform-price clearing on tiny markets computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from market_emulator.clearing import ClearingInputError, clear, merit_order

CAP, FLOOR = 14500.0, -1000.0
P = np.array([10.0, 20.0, 30.0])
Q = np.array([100.0, 100.0, 100.0])


def mo(price, mw, demand):
    return merit_order(price, mw, demand, CAP, FLOOR)


def test_marginal_offer_sets_the_price_and_is_partly_dispatched():
    r = mo(P, Q, 150)
    assert float(r.price_aud_per_mwh) == 20.0
    assert r.dispatch_mw.tolist() == [100.0, 50.0, 0.0]
    assert float(r.unserved_mw) == 0.0


def test_an_offer_exactly_used_up_is_marginal():
    r = mo(P, Q, 200)
    assert float(r.price_aud_per_mwh) == 20.0  # the 30 $/MWh offer is not needed
    assert r.dispatch_mw.tolist() == [100.0, 100.0, 0.0]


def test_ties_at_the_margin_share_pro_rata():
    # 80 MW left for 200 MW tied at 20 $/MWh: each gets 40 % of its offer.
    r = mo([10.0, 20.0, 20.0, 30.0], [100.0, 50.0, 150.0, 100.0], 180)
    assert float(r.price_aud_per_mwh) == 20.0
    np.testing.assert_allclose(r.dispatch_mw, [100.0, 20.0, 60.0, 0.0])


def test_shortage_clears_at_the_cap_and_reports_unserved():
    r = mo(P, Q, 350)
    assert float(r.price_aud_per_mwh) == CAP
    assert r.dispatch_mw.tolist() == [100.0, 100.0, 100.0]
    assert float(r.unserved_mw) == 50.0


def test_zero_demand_and_zero_mw_offers():
    r = mo([5.0, 10.0, 20.0], [0.0, 100.0, 100.0], 0.0)
    assert float(r.price_aud_per_mwh) == 10.0  # a 0 MW offer takes no part
    assert r.dispatch_mw.tolist() == [0.0, 0.0, 0.0]
    r = mo([5.0, 10.0], [0.0, 100.0], 50.0)
    assert float(r.price_aud_per_mwh) == 10.0
    # Nothing offered: the next MW cannot be served, so the price is the cap (and adding
    # an offer can only lower it).
    r = mo([-1000.0], [0.0], 0.0)
    assert float(r.price_aud_per_mwh) == CAP and float(r.unserved_mw) == 0.0


def test_negative_prices_down_to_the_floor():
    r = mo([-1000.0, -50.0, 40.0], [100.0, 100.0, 100.0], 150)
    assert float(r.price_aud_per_mwh) == -50.0


def test_batch_equals_one_interval_at_a_time():
    rng = np.random.default_rng(3)
    prices = rng.choice([5.0, 20.0, 35.0, 80.0], size=(50, 6))
    mws = rng.uniform(0, 100, size=(50, 6))
    demand = rng.uniform(0, 700, size=50)
    caps = np.where(np.arange(50) < 25, 14200.0, 14500.0)
    batch = merit_order(prices, mws, demand, caps, FLOOR)
    for i in range(50):
        one = merit_order(prices[i], mws[i], demand[i], caps[i], FLOOR)
        # Two engines (scalar one interval, vectorised batch): the price must be the same
        # number; MW sums may differ in the last bit (different summation order).
        assert float(one.price_aud_per_mwh) == batch.price_aud_per_mwh[i]
        np.testing.assert_allclose(one.dispatch_mw, batch.dispatch_mw[i], rtol=1e-12, atol=1e-9)
        assert float(one.unserved_mw) == pytest.approx(batch.unserved_mw[i], rel=1e-12, abs=1e-9)


def test_scalar_and_batched_engines_agree_on_large_stacks():
    # Small stacks take the scalar path, large ones (and batches) the vectorised one.
    rng = np.random.default_rng(11)
    for _ in range(200):
        n = int(rng.integers(1, 200))
        prices = rng.choice([-30.0, 10.0, 55.0, 90.0, 300.0], size=n)
        mws = rng.choice([0.0, 20.0, 75.5, 300.0], size=n)
        demand = float(rng.uniform(0, 1.1 * mws.sum() + 1))
        one = merit_order(prices, mws, demand, CAP, FLOOR)
        batch = merit_order(prices[None], mws[None], np.array([demand]), CAP, FLOOR)
        assert float(one.price_aud_per_mwh) == batch.price_aud_per_mwh[0]
        np.testing.assert_allclose(one.dispatch_mw, batch.dispatch_mw[0], rtol=1e-12, atol=1e-9)
        assert float(one.unserved_mw) == pytest.approx(batch.unserved_mw[0], abs=1e-9)


def _clear(demand, price, power, **kw):
    return clear(P, Q, demand, bid_price_aud_per_mwh=price, bid_power_mw=power,
                 cap_aud_per_mwh=CAP, floor_aud_per_mwh=FLOOR, **kw)


def test_battery_generation_offer_joins_the_stack():
    r = _clear(150, 15.0, 100.0)
    assert r.price_aud_per_mwh == 15.0  # 100 @ 10, then the battery's 100 @ 15 is marginal
    assert r.battery_dispatch_mw == 50.0
    assert r.offer_dispatch_mw.tolist() == [100.0, 0.0, 0.0]


def test_battery_tied_with_the_marginal_offer_shares_pro_rata():
    # The paper's MPC bids the forecast price: it ties with the marginal offer.
    r = _clear(150, 20.0, 100.0)
    assert r.price_aud_per_mwh == 20.0
    assert r.battery_dispatch_mw == 25.0 and r.offer_dispatch_mw.tolist() == [100.0, 25.0, 0.0]


def test_battery_never_replaces_an_offer_unless_faithful():
    r = _clear(300, 40.0, 100.0)
    assert r.price_aud_per_mwh == 30.0 and r.battery_dispatch_mw == 0.0
    assert r.offer_dispatch_mw.tolist() == [100.0, 100.0, 100.0]
    f = _clear(300, 40.0, 100.0, replace_last_offer=True)  # the authors' code
    assert f.price_aud_per_mwh == 40.0 and f.battery_dispatch_mw == 100.0
    assert f.offer_dispatch_mw.tolist() == [100.0, 100.0, 0.0]


def test_battery_load_added_to_demand():
    r = _clear(150, 20.0, -100.0)
    assert r.price_aud_per_mwh == 30.0  # demand 250 MW: the 30 $/MWh offer is marginal
    assert r.battery_dispatch_mw == -100.0
    assert r.offer_dispatch_mw.tolist() == [100.0, 100.0, 50.0]


def test_battery_load_in_shortage_is_curtailed_first_at_the_cap():
    r = _clear(250, 20.0, -100.0)
    assert r.price_aud_per_mwh == CAP
    assert r.battery_dispatch_mw == -50.0 and r.unserved_mw == 50.0


@pytest.mark.parametrize(("bid_price", "load", "price"), [
    (15.0, 0.0, 20.0),     # the market is already above the bid: nothing bought
    (25.0, -50.0, 25.0),   # buys the 50 MW offered at or below 25 and sets the price
    (35.0, -100.0, 30.0),  # fully served: the 30 $/MWh offer stays marginal
])
def test_battery_load_as_price_responsive_demand_bid(bid_price, load, price):
    r = _clear(150, bid_price, -100.0, load_rule="demand_bid")
    assert r.battery_dispatch_mw == load and r.price_aud_per_mwh == price


@pytest.mark.parametrize("kwargs", [
    {"offer_price": [np.nan, 1.0]},
    {"offer_mw": [-1.0, 1.0]},
    {"offer_price": [15000.0, 1.0]},
    {"demand_mw": -1.0},
    {"demand_mw": np.inf},
])
def test_bad_input_is_rejected(kwargs):
    args = {"offer_price": [10.0, 20.0], "offer_mw": [1.0, 1.0], "demand_mw": 1.0} | kwargs
    with pytest.raises(ClearingInputError):
        merit_order(args["offer_price"], args["offer_mw"], args["demand_mw"], CAP, FLOOR)


def test_bad_battery_bid_is_rejected():
    for price, power in [(np.nan, 10.0), (20.0, np.inf), (20000.0, 10.0), (None, -10.0)]:
        with pytest.raises(ClearingInputError):
            _clear(100, price, power)
