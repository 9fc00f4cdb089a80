"""A hostile peer against the real bidder process: what once silenced it, stopped it or
reset it mid-run is refused, named and counted, and the run is exactly the one the real
market and bidder make (the in-process run, bit for bit)."""

from __future__ import annotations

import queue
import re
import threading
import time

from gateway.keys import Keys
from gateway.messages import MarketState, MarketStatus, Telemetry, decode, encode
from gateway.session import QOS, ZenohConfig, free_tcp_port, open_session
from tests.services.helpers import simulate_csv, start, write_config

KEYS = Keys()
INTERVALS = 97


def test_forged_market_messages_do_not_silence_stop_or_reset_the_bidder(tmp_path) -> None:
    """On the bidder's own keys, from a peer it is connected to (no access control):
    at state 5 a telemetry with the real epoch for interval 2^53; at state 10 a state for
    interval 2^53 - 1 with its telemetry; at state 20 a "finished" status with the real
    epoch and span; all along, five statuses a second announcing made-up epochs. Once,
    the first left 220 of 241 intervals without a bid, the second 77 of 97, the third
    made the bidder exit at interval 21, the fourth reset its controller at each (16
    of 97 bids differed). Now the bidder bids in every interval, stays in one epoch,
    exits 0 when the run really finishes, and says what it refused."""
    cfg = write_config(tmp_path, end="2018-06-04T00:00:00")  # 97 intervals
    emu_ep, own = (f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(2))
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out"), "--no-figures", "--listen", emu_ep)
    done = threading.Event()
    sent: list[str] = []
    with open_session(ZenohConfig(listen=(own,), connect=(emu_ep,))) as session:
        states: queue.Queue = queue.Queue()
        session.declare_subscriber(KEYS.state, lambda s: states.put(s.payload.to_bytes()))
        pubs = {name: session.declare_publisher(key, **QOS[qos].publisher_kwargs())
                for name, key, qos in (("state", KEYS.state, "market"),
                                       ("telemetry", KEYS.telemetry("battery"), "market"),
                                       ("status", KEYS.status, "market"))}

        def telemetry(epoch: str, t: int) -> bytes:
            return encode(Telemetry(agent_id="battery", interval_id=t, soe_mwh=500.0,
                                    soe_min_mwh=0.0, soe_max_mwh=1029.0,
                                    max_discharge_mw=300.0, max_charge_mw=300.0, epoch=epoch))

        def forge() -> None:
            made_up = 0
            next_status = time.monotonic()
            while not done.is_set():
                if time.monotonic() >= next_status:
                    made_up += 1
                    pubs["status"].put(encode(MarketStatus(
                        market_id="emulated", epoch=f"made-up-{made_up}", status="running",
                        next_interval_id=0, intervals=INTERVALS)))
                    next_status += 0.2
                try:
                    st = decode(states.get(timeout=0.05), MarketState)
                except queue.Empty:
                    continue
                if st.interval_id == 5 and "telemetry" not in sent:
                    pubs["telemetry"].put(telemetry(st.epoch, 2**53))
                    sent.append("telemetry")
                elif st.interval_id == 10 and "state" not in sent:
                    far = 2**53 - 1
                    pubs["telemetry"].put(telemetry(st.epoch, far - 1))
                    pubs["state"].put(encode(MarketState(**{
                        **{f: getattr(st, f) for f in st.__struct_fields__},
                        "interval_id": far})))
                    sent.append("state")
                elif st.interval_id == 20 and "finished" not in sent:
                    pubs["status"].put(encode(MarketStatus(
                        market_id="emulated", epoch=st.epoch, status="finished",
                        next_interval_id=INTERVALS, intervals=INTERVALS)))
                    sent.append("finished")

        worker = threading.Thread(target=forge, daemon=True)
        worker.start()
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", emu_ep,
                       "--connect", own, "--exit-on-finish")
        assert emu.wait(300) == 0, emu.output()
        assert bidder.wait(60) == 0, bidder.output()
        done.set()
        worker.join(5)
    assert sent == ["telemetry", "state", "finished"]
    out = bidder.output()
    assert f"{INTERVALS} bids sent over 1 epoch(s)" in out, out
    bad = eval(re.search(r"bad input (\{.*?\})", out).group(1))  # noqa: S307
    assert bad.get("telemetry_out_of_span") == 2, bad
    assert bad.get("state_out_of_span") == 1, bad
    assert bad.get("status_finished_early") == 1, bad
    assert "missing_telemetry" not in bad, bad
    assert (tmp_path / "out" / "intervals.csv").read_text() == \
        simulate_csv(cfg, tmp_path / "sim")
