"""The feed's pure core on real AEMO reports and hand-made streams."""

from __future__ import annotations

from datetime import datetime, timedelta
from pathlib import Path

import pytest

from market_emulator.feed import (
    FeedInterval,
    IntervalSequencer,
    intervals_of_report,
    shadow_settle,
)
from market_emulator.mms import read_report, reports_from_bytes

REPORTS = Path(__file__).resolve().parents[1] / "data" / "aemo_reports"
DAY1 = REPORTS / "PUBLIC_PRICES_201806010000_20180602040532.zip"
DISPATCHIS = REPORTS / "PUBLIC_DISPATCHIS_202512270005_0000000495867501.CSV"


def test_dispatchis_gives_the_region_price_and_demand():
    items, rejected = intervals_of_report(read_report(DISPATCHIS), "SA1", 5)
    assert rejected == []
    assert len(items) == 1
    it = items[0]
    assert it.interval_end == datetime(2025, 12, 27, 0, 5)
    # The report's own rows (DISPATCH,PRICE v5 and DISPATCH,REGIONSUM v9) for SA1.
    text = DISPATCHIS.read_text()
    price_row = next(r for r in text.splitlines() if r.startswith("D,DISPATCH,PRICE,5,")
                     and ",SA1," in r).split(",")
    demand_row = next(r for r in text.splitlines() if r.startswith("D,DISPATCH,REGIONSUM,9,")
                      and ",SA1," in r).split(",")
    assert it.price_aud_per_mwh == float(price_row[9])  # RRP
    assert it.demand_mw == float(demand_row[9])  # TOTALDEMAND
    assert read_report(DISPATCHIS).footer_line_count == 985


def test_public_prices_day_at_both_resolutions_without_intervention_rows():
    report = read_report(DAY1)
    five, rejected5 = intervals_of_report(report, "SA1", 5)
    thirty, rejected30 = intervals_of_report(report, "SA1", 30)
    assert rejected5 == rejected30 == []
    assert len(five) == 288 and len(thirty) == 48  # one market day, 04:05 .. 04:00
    assert five[0].interval_end == datetime(2018, 6, 1, 4, 5)
    assert thirty[-1].interval_end == datetime(2018, 6, 2, 4, 0)
    ends = [i.interval_end for i in five]
    assert ends == sorted(set(ends))  # one row per interval: no duplicates, no intervention
    # Against the table itself: the newest DREGION version, INTERVENTION 0 rows for SA1.
    t = report.table("DREGION")
    rows = [r for r in t.rows if r[t.columns.index("REGIONID")] == "SA1"
            and r[t.columns.index("INTERVENTION")] == "0"]
    assert [i.price_aud_per_mwh for i in five] == [float(r[t.columns.index("RRP")]) for r in rows]


def test_a_malformed_row_is_rejected_and_the_rest_kept():
    text = DISPATCHIS.read_text()
    bad = text.replace(",SA1,20251226241,0,", ",SA1,20251226241,0,not-a-price-", 1)
    assert bad != text
    items, rejected = intervals_of_report(reports_from_bytes("x.CSV", bad.encode())[0],
                                          "SA1", 5)
    assert items == [] and len(rejected) >= 1
    assert any("RRP" in r.reason or "float" in r.reason for r in rejected)
    # Another region of the same report is unaffected.
    items, _ = intervals_of_report(reports_from_bytes("x.CSV", bad.encode())[0], "NSW1", 5)
    assert len(items) == 1


def test_a_truncated_report_says_so():
    data = DISPATCHIS.read_bytes()
    report = reports_from_bytes("cut.CSV", data[: len(data) // 2])[0]
    assert any("footer" in p.reason for p in report.problems)
    _, rejected = intervals_of_report(report, "SA1", 5)
    assert any("footer" in r.reason for r in rejected)


def _it(minute: int, price: float = 50.0) -> FeedInterval:
    return FeedInterval(datetime(2018, 6, 1) + timedelta(minutes=30 * minute), "SA1", price,
                        1000.0, 30, "test")


def test_sequencer_orders_drops_duplicates_counts_late_and_reports_gaps():
    seq = IntervalSequencer(30)
    seq.push([_it(2), _it(1), _it(1)])
    assert [i.interval_end.minute for i in seq.pop()] == [30, 0]  # 00:30 then 01:00
    seq.push([_it(5)])  # 3 and 4 are missing
    out = seq.pop()
    assert [i.interval_end for i in out] == [_it(5).interval_end]
    assert seq.stats.gaps == [(_it(2).interval_end.isoformat(), _it(5).interval_end.isoformat(),
                               2)]
    seq.push([_it(3), _it(5), _it(2)])  # late, duplicate, duplicate
    assert seq.pop() == []
    assert (seq.stats.late, seq.stats.duplicates) == (1, 3)


def test_sequencer_fills_short_gaps_only_up_to_the_limit():
    seq = IntervalSequencer(30, max_fill_intervals=1)
    seq.push([_it(1, 10.0), _it(3, 30.0), _it(6, 60.0)])
    out = seq.pop()
    assert [(i.interval_end, i.price_aud_per_mwh, i.estimated) for i in out] == [
        (_it(1).interval_end, 10.0, False), (_it(2).interval_end, 10.0, True),
        (_it(3).interval_end, 30.0, False), (_it(6).interval_end, 60.0, False)]
    assert seq.stats.filled == 1 and len(seq.stats.gaps) == 2  # the 2-interval gap: not filled


def test_sequencer_resumes_after_the_last_published_interval():
    seq = IntervalSequencer(30, last_published=_it(3).interval_end)
    seq.push([_it(i) for i in range(1, 6)])
    assert [i.interval_end for i in seq.pop()] == [_it(4).interval_end, _it(5).interval_end]
    assert seq.stats.duplicates == 3


@pytest.mark.parametrize("price, bid_price, mw, dispatched, revenue", [
    (80.0, 70.0, 100.0, 100.0, 80.0 * 100 * 0.5),     # offer below the price: sold
    (80.0, 80.0, 100.0, 100.0, 80.0 * 100 * 0.5),     # at the price: sold
    (80.0, 90.0, 100.0, 0.0, 0.0),                    # above it: not dispatched
    (-20.0, 10.0, -50.0, -50.0, -20.0 * -50 * 0.5),   # charge bid above a negative price
    (30.0, 10.0, -50.0, 0.0, 0.0),                    # price above the charge bid
])
def test_price_taker_shadow_settlement(price, bid_price, mw, dispatched, revenue):
    r = shadow_settle(price, bid_price, mw, 0.5)
    assert r.dispatched_power_mw == dispatched
    assert r.revenue_aud == pytest.approx(revenue, abs=0)
    assert r.settlement_price_aud_per_mwh == price


def test_the_papers_load_rule_serves_a_charge_whatever_its_price():
    """``add_to_demand`` (the paper's, the emulator's under that config): a charge is
    added to the demand, so the shadow buys at any published price, as the emulator
    would; a sale still clears only at or below the price; every load band is bought."""
    from gateway.messages import BandBid

    got = shadow_settle(30.0, -999.99, -50.0, 0.5, load_rule="add_to_demand")
    assert (got.dispatched_power_mw, got.revenue_aud) == (-50.0, 30.0 * -50.0 * 0.5)
    assert shadow_settle(30.0, -999.99, -50.0, 0.5).dispatched_power_mw == 0.0  # demand_bid
    assert shadow_settle(80.0, 90.0, 100.0, 0.5,
                         load_rule="add_to_demand").dispatched_power_mw == 0.0
    bands = BandBid(trading_day="2018-06-02",
                    generation_price_aud_per_mwh=(300.0,) + (10000.0,) * 9,
                    generation_mw=(0.0,) * 10, max_generation_mw=0.0,
                    load_price_aud_per_mwh=(-1000.0, 10.0) + (20.0,) * 8,
                    load_mw=(100.0, 50.0) + (0.0,) * 8, max_load_mw=150.0)
    assert shadow_settle(30.0, 0.0, 0.0, 0.5, bands=bands).reason.startswith("no band")
    every = shadow_settle(30.0, 0.0, 0.0, 0.5, bands=bands, load_rule="add_to_demand")
    assert every.dispatched_power_mw == -150.0
    with pytest.raises(ValueError, match="unknown battery load rule"):
        shadow_settle(30.0, 10.0, -50.0, 0.5, load_rule="sometimes")


def test_estimated_price_impact_moves_the_settlement_price_against_the_battery():
    sell = shadow_settle(100.0, 50.0, 200.0, 0.5, impact_aud_per_mwh_per_mw=0.1)
    assert sell.settlement_price_aud_per_mwh == 100.0 - 0.1 * 200
    assert sell.revenue_aud == 80.0 * 200 * 0.5
    buy = shadow_settle(20.0, 50.0, -100.0, 0.5, impact_aud_per_mwh_per_mw=0.1)
    assert buy.settlement_price_aud_per_mwh == 30.0
    floor = shadow_settle(-990.0, -1000.0, 300.0, 0.5, impact_aud_per_mwh_per_mw=1.0)
    assert floor.settlement_price_aud_per_mwh == -1000.0
    assert shadow_settle(50.0, None, 0.0, 0.5).reason == "no bid"


def test_the_feed_settles_a_shadow_request_by_its_own_rule(paper_config):
    """A learner's second bid, on a real feed: settled like the applied one (price-taker
    at the published price), the plant untouched."""
    from datetime import datetime, timedelta

    from gateway.messages import Bid, BidInfo
    from market_emulator.feed import FeedInterval
    from market_emulator.shadow import ShadowMarket

    market = ShadowMarket(paper_config, market_id="m", agent_id="battery", epoch="e")
    market.plant.apply(-300.0)  # 150 MWh in
    it = FeedInterval(datetime(2018, 6, 2, 12, 0), "SA1", 80.0, 1500.0, 30, "test")
    fc = market.forecaster(it.interval_end - timedelta(minutes=30))
    fc.observe(0, 70.0, 1500.0)

    def other(power: float, price: float, **bid):
        st, tel = market.open(1, it.interval_end, fc)
        info = BidInfo(shadow_power_mw=power, shadow_price_aud_per_mwh=price)
        got = market.settle(st, tel, Bid(agent_id="battery", interval_id=1,
                                         price_aud_per_mwh=70.0, power_mw=0.0, abstain=True,
                                         info=info, **bid), it, 1)
        assert got.result.dispatched_power_mw == 0.0 and got.reason == "abstained"
        return got.other

    sold = other(100.0, 75.0)
    assert (sold.dispatched_power_mw, sold.revenue_aud) == (100.0, 100.0 * 80.0 * 0.5)
    assert other(100.0, 85.0).dispatched_power_mw == 0.0  # above RRP
    assert other(400.0, 75.0).dispatched_power_mw == 0.0  # infeasible
    st, tel = market.open(1, it.interval_end, fc)
    assert market.settle(st, tel, Bid(agent_id="battery", interval_id=1, price_aud_per_mwh=1.0,
                                      power_mw=1.0), it, 1).other is None
    assert market.plant.soe_mwh == 150.0 - 1.0 * 0.5  # only the applied 1 MW moved it


def test_a_second_row_with_other_values_is_named_as_a_conflict():
    """Pending or already published, a second row for an interval is a duplicate; with
    another price it is also named: which report's values were used, which not."""
    seq = IntervalSequencer(30)
    first = FeedInterval(_it(1).interval_end, "SA1", 50.0, 1500.0, 30, "report A")
    same = FeedInterval(_it(1).interval_end, "SA1", 50.0, 1500.0, 30, "report B")
    other = FeedInterval(_it(1).interval_end, "SA1", 99.0, 1500.0, 30, "report C")
    seq.push([first, same, other])
    assert seq.pop() == [first]
    seq.push([FeedInterval(_it(1).interval_end, "SA1", 7.0, 1400.0, 30, "report D")])
    assert seq.stats.duplicates == 3
    assert len(seq.stats.conflicts) == 2
    assert "50.0 $/MWh, 1500.0 MW from report A used" in seq.stats.conflicts[0]
    assert "99.0 $/MWh, 1500.0 MW from report C not" in seq.stats.conflicts[0]
    assert "7.0 $/MWh, 1400.0 MW from report D not" in seq.stats.conflicts[1]


def test_the_next_state_carries_the_price_the_battery_met(paper_config):
    """With an estimated impact, the MarketState's last clearing price is the battery's
    settlement price (what a price-maker learns its impact from), not the published one;
    the forecaster still learns the published price."""
    from datetime import datetime, timedelta

    import msgspec

    from gateway.messages import Bid
    from market_emulator.shadow import ShadowMarket

    cfg = msgspec.structs.replace(paper_config, feed=msgspec.structs.replace(
        paper_config.feed, impact_aud_per_mwh_per_mw=0.1))
    market = ShadowMarket(cfg, market_id="m", agent_id="battery", epoch="e")
    market.plant.soe_mwh = 500.0
    it = FeedInterval(datetime(2018, 6, 2, 12, 0), "SA1", 80.0, 1500.0, 30, "test")
    fc = market.forecaster(it.interval_end - timedelta(minutes=30))
    fc.observe(0, 70.0, 1500.0)
    st, tel = market.open(1, it.interval_end, fc)
    assert st.last_clearing_price_aud_per_mwh == 70.0  # nothing settled yet: published
    done = market.settle(st, tel, Bid(agent_id="battery", interval_id=1,
                                      price_aud_per_mwh=50.0, power_mw=200.0), it, 1)
    assert done.result.settlement_price_aud_per_mwh == 80.0 - 0.1 * 200
    fc.observe(1, it.price_aud_per_mwh, it.demand_mw)
    st, _ = market.open(2, it.interval_end + timedelta(minutes=30), fc)
    assert st.last_clearing_price_aud_per_mwh == 60.0 and fc.history.price[-1] == 80.0
