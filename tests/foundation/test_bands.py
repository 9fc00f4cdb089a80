"""The NEM's band-bid rules (foundation.bands): each rule a named rejection, the trading
day's prices fixed, a rebid's reason."""

from __future__ import annotations

import msgspec
import pytest

from foundation.bands import (
    BAND_REJECTIONS,
    N_BANDS,
    BandBook,
    check_bands,
    effective_mw,
    trading_day,
)
from gateway.messages import BandBid

PRICES = tuple(float(p) for p in (0, 20, 40, 60, 80, 120, 200, 300, 1000, 5000))
ZERO = (0.0,) * N_BANDS
LIMITS = dict(floor_aud_per_mwh=-1000.0, cap_aud_per_mwh=14_500.0, max_discharge_mw=300.0,
              max_charge_mw=300.0, load_rule="demand_bid")


def bid(**kw) -> BandBid:
    base = dict(trading_day="2018-06-02", generation_price_aud_per_mwh=PRICES,
                generation_mw=(50.0,) + ZERO[1:], max_generation_mw=50.0,
                load_price_aud_per_mwh=tuple(-1000.0 + 10 * i for i in range(N_BANDS)),
                load_mw=ZERO, max_load_mw=0.0)
    return BandBid(**{**base, **kw})


def kind(b: BandBid, **limits) -> str | None:
    why = check_bands(b, **{**LIMITS, **limits})
    return None if why is None else why.kind


def test_a_valid_bid_passes():
    assert kind(bid()) is None


@pytest.mark.parametrize(("change", "expected"), [
    (dict(generation_price_aud_per_mwh=PRICES[:9]), "band_count"),
    (dict(load_mw=ZERO[:9]), "band_count"),
    # non-monotone: band 4 below band 3
    (dict(generation_price_aud_per_mwh=(0, 20, 40, 30, 80, 120, 200, 300, 1000, 5000)),
     "band_prices_not_increasing"),
    (dict(generation_price_aud_per_mwh=(0, 20, 40, 40, 80, 120, 200, 300, 1000, 5000)),
     "band_prices_not_increasing"),  # equal is not increasing
    (dict(generation_price_aud_per_mwh=PRICES[:9] + (20_000.0,)), "band_price_outside_limits"),
    (dict(load_price_aud_per_mwh=(-2000.0,) + PRICES[1:]), "band_price_outside_limits"),
    (dict(generation_mw=(-1.0,) + ZERO[1:]), "band_availability_negative"),
    (dict(max_load_mw=-5.0), "band_availability_negative"),
    (dict(max_generation_mw=301.0), "max_availability_above_capacity"),
])
def test_each_broken_rule_is_named(change, expected):
    assert expected in BAND_REJECTIONS
    assert kind(bid(**change)) == expected


def test_sides_may_not_cross():
    # Load up to $100 with generation offered from $0: the battery would buy its own MW.
    crossing = bid(load_price_aud_per_mwh=(-900.0, -800, -700, -600, -500, -400, -300, -200,
                                           -100, 100.0),
                   load_mw=ZERO[:9] + (10.0,), max_load_mw=10.0)
    assert kind(crossing) == "band_sides_cross"
    assert kind(crossing, load_rule="add_to_demand") == "band_both_sides"
    # Empty generation bands do not count: a pure load bid priced anywhere passes.
    assert kind(msgspec.structs.replace(crossing, generation_mw=ZERO, max_generation_mw=0.0)) is None
    # A maximum of 0 empties the bands it caps.
    assert kind(msgspec.structs.replace(crossing, max_generation_mw=0.0)) is None


def test_maximum_availability_caps_bands_in_dispatch_order():
    assert effective_mw((20.0, 30.0, 40.0), 45.0) == [20.0, 25.0, 0.0]
    assert effective_mw((20.0, 30.0), 100.0) == [20.0, 30.0]


@pytest.mark.parametrize(("end", "day"), [
    ("2018-06-02T04:05:00", "2018-06-02"),   # the trading day's first 5-minute interval
    ("2018-06-02T04:30:00", "2018-06-02"),   # its first 30-minute interval
    ("2018-06-03T04:00:00", "2018-06-02"),   # its last
    ("2018-06-02T00:30:00", "2018-06-01"),   # after midnight: still the day before
])
def test_trading_days_run_from_4_am(end, day):
    assert trading_day(end) == day


def test_a_trading_day_fixes_prices_and_rebids_need_a_reason():
    book = BandBook()
    first = bid()
    assert book.violation(first, "2018-06-02T04:30:00") is None  # the day's first bid
    book.count(first)
    # The same availabilities again: not a rebid.
    assert book.violation(first, "2018-06-02T05:00:00") is None
    # More MW in band 1: a rebid, refused without a reason, taken with one.
    more = msgspec.structs.replace(first, generation_mw=(80.0,) + ZERO[1:], max_generation_mw=80.0)
    assert book.violation(more, "2018-06-02T05:00:00").kind == "rebid_without_reason"
    reasoned = msgspec.structs.replace(more, rebid_reason="0455P forecast price up: plan change")
    assert book.violation(reasoned, "2018-06-02T05:00:00") is None
    book.count(reasoned)
    # A price change mid-day: refused, with a reason or not.
    repriced = msgspec.structs.replace(reasoned, generation_price_aud_per_mwh=(5.0,) + PRICES[1:],
                                   rebid_reason="want a better price")
    why = book.violation(repriced, "2018-06-02T12:00:00")
    assert why.kind == "band_price_changed" and "band 1 is 5.0" in why.reason
    # A bid for another trading day than the interval's.
    assert book.violation(first, "2018-06-03T04:30:00").kind == "band_trading_day"
    # The next trading day: new prices are the day's first bid.
    tomorrow = msgspec.structs.replace(repriced, trading_day="2018-06-03", rebid_reason="")
    assert book.violation(tomorrow, "2018-06-03T04:30:00") is None


def test_band_bids_travel_on_the_wire():
    from gateway.messages import Bid, decode, encode

    b = Bid(agent_id="battery", interval_id=3, price_aud_per_mwh=60.0, power_mw=50.0,
            sequence=3000, bands=bid(rebid_reason="x" * 400))
    assert decode(encode(b), Bid) == b
    raw = msgspec.json.decode(encode(b))
    raw["bands"]["generation_mw"][0] = "NaN"
    with pytest.raises(Exception):
        decode(msgspec.json.encode(raw), Bid)
