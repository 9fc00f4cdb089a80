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


def test_the_emulator_writes_the_bids_that_counted_in_aemos_layout(tmp_path) -> None:
    """``pricemaker emulator --aemo-bids`` with the band bidder on a day and a half of the
    history market (two trading days): every bid that counted is in BIDPEROFFER_D, six
    dispatch intervals and two units each, its MAXAVAIL the bid's; each trading day's
    band prices are set once (no rebid changes them: NEM-legal as written)."""
    from datetime import datetime

    from foundation.config import ScenarioConfig, load_config
    from market_emulator.mms import read_report
    from tests.conftest import REPO

    cfg = msgspec.to_builtins(load_config(REPO / "configs" / "history.yaml"),
                              builtin_types=(datetime,))
    cfg["data"]["end"] = datetime(2018, 6, 3, 12, 0)
    cfg["mpc"]["forecast"] = "seasonal_day"
    path = tmp_path / "history.yaml"
    path.write_bytes(msgspec.yaml.encode(cfg))
    msgspec.yaml.decode(path.read_bytes(), type=ScenarioConfig)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "out"
    emu = start("emulator", tmp_path, "emulator", "--config", str(path), "--out", str(out),
                "--no-figures", "--listen", ep, "--aemo-bids")
    bid = start("bidder", tmp_path, "bidder", "--config", str(path), "--connect", ep,
                "--controller", "mpc_dp_bands", "--exit-on-finish")
    try:
        assert emu.wait(120) == 0, emu.output()[-3000:]
        assert bid.wait(30) == 0, bid.output()[-3000:]
    finally:
        emu.stop()
        bid.stop()
    rows = read_rows(out / "intervals.csv")
    counted = [r for r in rows if r["bid_price_aud_per_mwh"] != ""]
    assert len(rows) == 73 and len(counted) == 73
    per = read_report(out / "aemo_bids" / "PUBLIC_DVD_BIDPEROFFER_D.CSV")
    t = per.table("BID.BIDPEROFFER_D")
    assert per.complete and len(t.rows) == 73 * 2 * 6
    col = {c: i for i, c in enumerate(t.columns)}
    gen = [r for r in t.rows if r[col["DUID"]] == "PMKRG1"][5::6]  # each interval's last
    assert [float(r[col["MAXAVAIL"]]) for r in gen] == \
        [max(float(r["bid_power_mw"]), 0.0) for r in counted]
    day = read_report(out / "aemo_bids" / "PUBLIC_DVD_BIDDAYOFFER_D.CSV")
    d = day.table("BID.BIDDAYOFFER_D")
    dc = {c: i for i, c in enumerate(d.columns)}
    prices: dict = {}
    for r in d.rows:
        key = (r[dc["SETTLEMENTDATE"]], r[dc["DUID"]])
        bands = tuple(r[dc[f"PRICEBAND{i}"]] for i in range(1, 11))
        assert prices.setdefault(key, bands) == bands  # set once a trading day
        assert r[dc["ENTRYTYPE"]] == ("DAILY" if r is next(
            x for x in d.rows if (x[dc["SETTLEMENTDATE"]], x[dc["DUID"]]) == key) else "REBID")
    assert {k[0] for k in prices} == {"2018/06/01 00:00:00", "2018/06/02 00:00:00",
                                      "2018/06/03 00:00:00"}
