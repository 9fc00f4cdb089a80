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
