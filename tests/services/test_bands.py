"""NEM band bids through the market's gate over Zenoh: each broken rule a named, counted
rejection that neither counts nor closes a lockstep gate; valid bids, rebids included,
clear."""

from __future__ import annotations

import json
import queue

import msgspec

from foundation.bands import N_BANDS, trading_day
from gateway.keys import Keys
from gateway.messages import BandBid, Bid, MarketState, decode, encode
from gateway.session import QOS, ZenohConfig, free_tcp_port, open_session
from tests.services.helpers import read_rows, start, write_config

KEYS = Keys()
PRICES = tuple(float(p) for p in (0, 20, 40, 60, 80, 120, 200, 300, 1000, 5000))
ZERO = (0.0,) * N_BANDS


def _load(mw: float, day: str, reason: str = "") -> BandBid:
    return BandBid(trading_day=day, generation_price_aud_per_mwh=PRICES, generation_mw=ZERO,
                   max_generation_mw=0.0, load_price_aud_per_mwh=PRICES,
                   load_mw=ZERO[:9] + (mw,), max_load_mw=mw, rebid_reason=reason)


def test_band_bids_through_the_gate(tmp_path) -> None:
    cfg = write_config(tmp_path, end="2018-06-02T03:00:00")  # 7 half-hours of one trading day
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg),
                "--out", str(tmp_path / "out"), "--no-figures", "--listen", ep)
    replace = msgspec.structs.replace
    with open_session(ZenohConfig(connect=(ep,))) as session:
        states: queue.Queue = queue.Queue()
        session.declare_subscriber(KEYS.state, lambda s: states.put(s.payload.to_bytes()))
        pub = session.declare_publisher(KEYS.bid("battery"), **QOS["bid"].publisher_kwargs())
        token = session.liveliness().declare_token(KEYS.alive("bidder", "battery"))
        for _ in range(7):
            st = decode(states.get(timeout=60), MarketState)
            t, day = st.interval_id, trading_day(st.interval_end)
            assert day == "2018-06-01"  # 00:00 to 03:00 belong to the day that began 04:00
            standing = _load(100.0, day) if t < 2 else _load(200.0, day, "1400A plan change")
            bad = {
                1: [replace(standing, load_price_aud_per_mwh=(0, 20, 10) + PRICES[3:])],
                2: [_load(200.0, day)],  # a rebid without a reason
                3: [replace(standing, load_price_aud_per_mwh=PRICES[:9] + (6000.0,))],
                4: [replace(standing, generation_mw=(10.0,) + ZERO[1:], max_generation_mw=10.0),
                    replace(standing, load_mw=ZERO[:9] + (400.0,), max_load_mw=400.0)],
            }.get(t, [])
            if t == 4:
                standing = replace(standing, load_mw=ZERO, max_load_mw=0.0)
            for rev, bands in enumerate([*bad, standing], start=1):
                pub.put(encode(Bid(agent_id="battery", interval_id=t, price_aud_per_mwh=5000.0,
                                   power_mw=-sum(bands.load_mw), sequence=t * 1000 + rev,
                                   epoch=st.epoch, bands=bands)))
        assert emu.wait(60) == 0, emu.output()[-3000:]
        token.undeclare()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    service = summary["service"]
    assert service["bids_rejected"] == {
        "band_prices_not_increasing": 1, "rebid_without_reason": 1, "band_price_changed": 1,
        "band_both_sides": 1, "max_availability_above_capacity": 1}, service
    assert service["intervals_without_bid"] == 0
    rows = read_rows(tmp_path / "out" / "intervals.csv")
    assert [float(r["dispatched_power_mw"]) for r in rows] == \
        [-100.0, -100.0, -200.0, -200.0, 0.0, -200.0, -200.0]
    assert float(rows[-1]["soe_mwh"]) == 500.0
    assert summary["violations_after_shield"] == 0
