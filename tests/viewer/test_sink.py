"""The Rerun sink writes a real recording; Rerun's own reader gets back what was sent."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.keys import Keys
from gateway.messages import MeritOrder, encode
from tests.viewer.test_model import clearing, dispatch, state
from viewer.blueprint import blueprint
from viewer.model import ViewModel, nem_time_ns
from viewer.readback import read_recording
from viewer.sink import RerunSink, RerunTarget

K = Keys()


def test_a_saved_recording_reads_back_row_for_row(tmp_path):
    path = tmp_path / "rec.rrd"
    sink = RerunSink(RerunTarget("save", str(path)), recording_name="t",
                     blueprint=blueprint(K, "battery", "mpc"), battery_mw=300.0)
    m = ViewModel(K, label="mpc")
    m.alive(K.alive("emulator", "emulated"), True)
    n = 30
    for t in range(n):
        m.ingest(K.state, state(t))
        m.ingest(K.clearing, clearing(t, 10.0 * t))
        m.ingest(K.dispatch("battery"), dispatch(t, 1.0))
        if t % 10 == 9:  # three flushes, as the service does
            m.ingest(K.merit_order, encode(MeritOrder(
                market_id="emulated", epoch="e1", interval_id=t, interval_end="x",
                offer_price_aud_per_mwh=(10.0, 50.0, 300.0), offer_mw=(1000.0, 800.0, 0.0),
                offer_dispatched_mw=(1000.0, 500.0, 0.0), demand_mw=1500.0,
                clearing_price_aud_per_mwh=50.0, battery_price_aud_per_mwh=40.0,
                battery_power_mw=100.0, battery_dispatched_mw=100.0)))
            if t == 29:
                from gateway.messages import ResponseCurve

                m.ingest(K.response("battery"), encode(ResponseCurve(
                    agent_id="battery", epoch="e1", interval_id=t, served_mw=(0.0, 1000.0),
                    price_aud_per_mwh=(10.0, 50.0), served_max_mw=1800.0, points=60)))
            sink.write(m)
    sink.close()
    rec = read_recording(path)
    assert rec.blueprints == 1
    assert {"interval", "nem_time"} <= rec.timelines
    price = "pm/market/emulated/clearing/clearing_price_aud_per_mwh"
    assert rec.rows[price] == n
    np.testing.assert_array_equal(rec.intervals[price], np.arange(n))
    np.testing.assert_array_equal(rec.scalars[price], 10.0 * np.arange(n))
    assert rec.nem_time[price][0] == nem_time_ns("2018-06-02T00:00:00")
    assert rec.states["pm/alive/emulator"] == ["alive"]
    cum = "pm/market/emulated/dispatch/battery/cumulative_revenue_aud/mpc"
    np.testing.assert_array_equal(rec.scalars[cum], np.arange(1.0, n + 1))
    for bars in ("offers", "battery", "demand"):  # one merit order per flush
        assert rec.rows[f"pm/market/emulated/merit_order/{bars}"] == 3
    # Each bar spans its offer's MW (Rerun draws abscissa .. abscissa + width): the cheapest
    # offer to 1,000 MW, the battery's 100 MW at $40 next, then the $50 offer; drawn from
    # 1,200 MW (four times the 300 MW battery) below the 1,500 MW demand, so the cheapest
    # starts at 300 MW.
    offers = rec.bars["pm/market/emulated/merit_order/offers"][-1]
    np.testing.assert_array_equal(offers["abscissa"], [300.0, 1100.0])
    np.testing.assert_array_equal(offers["widths"], [700.0, 800.0])
    np.testing.assert_array_equal(offers["values"], [10.0, 50.0])
    battery = rec.bars["pm/market/emulated/merit_order/battery"][-1]
    np.testing.assert_array_equal(battery["abscissa"], [1000.0])
    learned = rec.bars["pm/agent/battery/response/bars"][-1]  # the bidder's learned stack
    np.testing.assert_array_equal(learned["abscissa"], [300.0, 1000.0])
    np.testing.assert_array_equal(learned["widths"], [700.0, 800.0])
    demand = rec.bars["pm/market/emulated/merit_order/demand"][-1]
    assert demand["abscissa"][0] + demand["widths"][0] / 2 == pytest.approx(1500.0)  # float32


def _curve_bid(t: int):
    """A curve: sell 50 MW at $40 and 100 MW more at $120 (at most 120 MW in all); buy
    80 MW at $20 and 40 MW more at -$5 (bands given in no order)."""
    from gateway.messages import BandBid, Bid

    return Bid(agent_id="battery", interval_id=t, price_aud_per_mwh=40.0, power_mw=50.0,
               epoch="e1", bands=BandBid(
                   trading_day="2018-06-01", generation_price_aud_per_mwh=(120.0, 40.0),
                   generation_mw=(100.0, 50.0), max_generation_mw=120.0,
                   load_price_aud_per_mwh=(-5.0, 20.0), load_mw=(40.0, 80.0),
                   max_load_mw=200.0, kind="curve"))


def test_offer_bars_by_hand():
    """Sales cheapest first from 0 MW, cut at their 120 MW maximum; purchases dearest
    first leftwards from 0 MW ($20 for the first 80 MW, -$5 for the next 40)."""
    from viewer.sink import offer_bars

    (s_at, s_w, s_p), (b_at, b_w, b_p) = offer_bars(_curve_bid(0).bands)
    np.testing.assert_array_equal(s_at, [0.0, 50.0])
    np.testing.assert_array_equal(s_w, [50.0, 70.0])
    np.testing.assert_array_equal(s_p, [40.0, 120.0])
    np.testing.assert_array_equal(b_at, [-80.0, -120.0])
    np.testing.assert_array_equal(b_w, [80.0, 40.0])
    np.testing.assert_array_equal(b_p, [20.0, -5.0])


def test_the_offer_curve_is_drawn_with_where_it_cleared(tmp_path):
    """Curve bids and their dispatch: one offer curve per flush, the newest interval
    dispatched since the last, with the red mark at the MW dispatched as tall as the
    clearing price; a flush of pair bids draws none."""
    from gateway.messages import Bid

    path = tmp_path / "rec.rrd"
    sink = RerunSink(RerunTarget("save", str(path)), recording_name="t",
                     blueprint=blueprint(K, "battery", "mpc"), battery_mw=300.0)
    m = ViewModel(K, label="mpc")
    for t in range(5):
        m.ingest(K.state, state(t))
        bid = _curve_bid(t) if t < 3 else Bid(agent_id="battery", interval_id=t,
                                               price_aud_per_mwh=40.0, power_mw=50.0,
                                               epoch="e1")
        m.ingest(K.bid("battery"), encode(bid))
        m.ingest(K.clearing, clearing(t, 80.0))
        m.ingest(K.dispatch("battery"), dispatch(t, 1.0))  # 100 MW at $80
        if t in (1, 2, 4):  # the last flush holds pairs only
            sink.write(m)
    sink.close()
    rec = read_recording(path)
    base = f"{K.bid('battery')}/offer_curve"
    assert rec.rows[f"{base}/sell"] == 2 and rec.rows[f"{base}/buy"] == 2
    assert [b["interval"] for b in rec.bars[f"{base}/sell"]] == [1, 2]
    sell = rec.bars[f"{base}/sell"][-1]
    np.testing.assert_array_equal(sell["abscissa"], [0.0, 50.0])
    np.testing.assert_array_equal(sell["values"], [40.0, 120.0])
    cleared = rec.bars[f"{base}/cleared"][-1]
    assert cleared["abscissa"][0] + cleared["widths"][0] / 2 == pytest.approx(100.0)
    assert cleared["values"][0] == 80.0
