"""Properties of clearing that must hold for any stack (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from market_emulator.clearing import clear, merit_order

CAP, FLOOR = 14500.0, -1000.0
prices = st.one_of(st.sampled_from([-1000.0, -20.0, 0.0, 15.0, 40.0, 95.0, 300.0, CAP]),
                   st.floats(FLOOR, CAP))
mws = st.floats(0.0, 500.0)


@st.composite
def stacks(draw):
    n = draw(st.integers(1, 20))
    p = np.array(draw(st.lists(prices, min_size=n, max_size=n)))
    q = np.array(draw(st.lists(mws, min_size=n, max_size=n)))
    demand = draw(st.floats(0.0, 1.2 * float(q.sum()) + 10.0))
    return p, q, demand


@settings(max_examples=400, deadline=None)
@given(stacks())
def test_supply_meets_served_demand_and_respects_offers(stack):
    p, q, d = stack
    r = merit_order(p, q, d, CAP, FLOOR)
    served = float(r.dispatch_mw.sum())
    assert abs(served - min(d, q.sum())) <= 1e-6 * max(1.0, d)
    assert abs(served + float(r.unserved_mw) - d) <= 1e-6 * max(1.0, d)
    assert np.all(r.dispatch_mw >= 0) and np.all(r.dispatch_mw <= q + 1e-9)
    assert FLOOR <= float(r.price_aud_per_mwh) <= CAP


@settings(max_examples=400, deadline=None)
@given(stacks())
def test_no_offer_is_dispatched_before_a_cheaper_one_is_full(stack):
    p, q, d = stack
    r = merit_order(p, q, d, CAP, FLOOR)
    for i in np.flatnonzero(r.dispatch_mw > 1e-9):
        cheaper = (p < p[i]) & (q > 0)
        np.testing.assert_allclose(r.dispatch_mw[cheaper], q[cheaper], rtol=1e-9, atol=1e-9)
        # and nothing dearer than the clearing price is dispatched
        assert p[i] <= float(r.price_aud_per_mwh)


def _battery(stack, price, power, rule="add_to_demand"):
    p, q, d = stack
    return clear(p, q, d, bid_price_aud_per_mwh=price, bid_power_mw=power, cap_aud_per_mwh=CAP,
                 floor_aud_per_mwh=FLOOR, load_rule=rule)


@settings(max_examples=300, deadline=None)
@given(stacks(), prices, st.floats(0.0, 300.0), st.floats(0.0, 300.0))
def test_more_battery_generation_never_raises_the_price(stack, price, a, b):
    lo, hi = sorted((a, b))
    assert _battery(stack, price, hi).price_aud_per_mwh <= _battery(stack, price, lo).price_aud_per_mwh


@settings(max_examples=300, deadline=None)
@given(stacks(), prices, st.floats(0.0, 300.0), st.floats(0.0, 300.0),
       st.sampled_from(["add_to_demand", "demand_bid"]))
def test_more_battery_load_never_lowers_the_price(stack, price, a, b, rule):
    lo, hi = sorted((a, b))
    assert (_battery(stack, price, -hi, rule).price_aud_per_mwh
            >= _battery(stack, price, -lo, rule).price_aud_per_mwh)


@settings(max_examples=300, deadline=None)
@given(stacks(), prices, st.floats(0.0, 300.0))
def test_demand_bid_never_pays_above_its_price(stack, price, load):
    r = _battery(stack, price, -load, "demand_bid")
    if r.battery_dispatch_mw < 0:
        assert r.price_aud_per_mwh <= price
    assert -load - 1e-9 <= r.battery_dispatch_mw <= 0.0
