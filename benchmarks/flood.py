"""A hostile peer for the soak benchmark: floods the market's bid keys until told to stop.

    python benchmarks/flood.py ENDPOINT SECONDS COUNT_FILE [mixed|small|market] [USER PASSWORD]

Each round it answers the market's latest state with garbage bytes, oversized payloads,
bids for the wrong epoch, for another agent, with a negative or impossible sequence, and
of 1e308 MW (valid JSON, infeasible), and (``mixed``, the default) payloads of 32 KB and
1 MB, as fast as Zenoh takes them; ``small`` sends no large payload, so many more
messages a second (the harder case for a receiver that reads each); ``market`` adds, to
the small ones, what only the access-control router stops: on the bidder's keys a state
three intervals ahead with its telemetry and a "finished" status. With USER and PASSWORD
it joins as a client of the router at ENDPOINT as that user. Writes how many it sent to
COUNT_FILE when it stops (SIGTERM, or after SECONDS).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gateway.keys import Keys  # noqa: E402
from gateway.messages import MarketState, decode  # noqa: E402
from gateway.session import QOS, ZenohConfig, open_session  # noqa: E402


def main() -> None:
    endpoint, seconds, count_file = sys.argv[1], float(sys.argv[2]), Path(sys.argv[3])
    kind = sys.argv[4] if len(sys.argv) > 4 else "mixed"
    small, forge_market = kind in ("small", "market"), kind == "market"
    client = {"mode": "client", "user": sys.argv[5], "password": sys.argv[6]} \
        if len(sys.argv) > 6 else {}
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    keys = Keys()
    latest: list[MarketState | None] = [None]
    sent = 0
    with open_session(ZenohConfig(connect=(endpoint,), **client)) as session:
        def on_state(sample) -> None:
            try:
                latest[0] = decode(sample.payload.to_bytes(), MarketState)
            except Exception:  # noqa: BLE001 - a flood tool: ignore what it cannot read
                pass

        session.declare_subscriber(keys.state, on_state)
        ours = session.declare_publisher(keys.bid("battery"), **QOS["bid"].publisher_kwargs())
        other = session.declare_publisher(keys.bid("intruder"), **QOS["bid"].publisher_kwargs())
        market = {k: session.declare_publisher(k, **QOS["market"].publisher_kwargs())
                  for k in (keys.state, keys.status, keys.telemetry("battery"))}
        big = b"x" * 32_000  # over a Bid's 16 KiB: read, counted as oversize
        huge = b"x" * 1_000_000  # over the market's 64 KiB: Zenoh drops it unassembled
        deadline = time.monotonic() + seconds
        while not stop.is_set() and time.monotonic() < deadline:
            st = latest[0]
            t, e = (st.interval_id, st.epoch) if st else (0, "")

            def bid(**f) -> bytes:
                base = {"agent_id": "battery", "interval_id": t, "price_aud_per_mwh": 50.0,
                        "power_mw": 10.0, "sequence": t * 1000 + 999, "epoch": e}
                base.update(f)
                return json.dumps(base).encode()

            sizeable = () if small else ((ours, big), (ours, huge))
            for pub, payload in ((ours, b"\xff\x00 not json"), *sizeable,
                                 (ours, bid(epoch="not-this-one")),
                                 (other, bid(agent_id="intruder")),
                                 (ours, bid(sequence=-1)), (ours, bid(sequence=(t + 5) * 1000)),
                                 (ours, bid(power_mw=1e308)), (ours, bid(price_aud_per_mwh=1e308))):
                pub.put(payload)
                sent += 1
            if forge_market and st is not None:
                for key, payload in _market_forgeries(st):
                    market[key].put(payload)
                    sent += 1
    count_file.write_text(str(sent))


def _market_forgeries(st: MarketState) -> list[tuple[str, bytes]]:
    """A state three intervals ahead (its end where the epoch puts it), its telemetry,
    and a "finished" status: consistent, so only the router can keep them out."""
    from datetime import datetime, timedelta

    import msgspec

    from gateway.messages import MarketStatus, Telemetry, encode

    keys = Keys()
    ahead = st.interval_id + 3
    end = datetime.fromisoformat(st.interval_end) + timedelta(hours=3 * st.interval_hours)
    return [(keys.telemetry("battery"), encode(Telemetry(
                agent_id="battery", interval_id=ahead - 1, soe_mwh=1000.0, soe_min_mwh=0.0,
                soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0,
                epoch=st.epoch))),
            (keys.state, encode(msgspec.structs.replace(st, interval_id=ahead,
                                                        interval_end=end.isoformat()))),
            (keys.status, encode(MarketStatus(market_id=st.market_id, epoch=st.epoch,
                                              status="finished", next_interval_id=ahead + 1,
                                              intervals=ahead + 1)))]


if __name__ == "__main__":
    main()
