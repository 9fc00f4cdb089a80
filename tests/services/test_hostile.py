"""A hostile peer against the real emulator process: messages that once crashed it,
silenced its bidder or passed its gate are named rejections now, answered briefly, and
leave the run exactly as the real bids make it."""

from __future__ import annotations

import json
import queue

from gateway.keys import Keys
from gateway.messages import Bid, ErrorReport, MarketState, decode, encode
from gateway.session import QOS, ZenohConfig, free_tcp_port, open_session
from tests.services.helpers import drain, read_rows, start, wait_for, wait_market, write_config

KEYS = Keys()
INTERVALS = 13  # ending 2018-06-02 00:00 to 06:00


def _raw_bid(t: int, epoch: str, *, sequence: int | str, price: str = "50.0",
             power: str = "-20.0", agent: str = "battery") -> bytes:
    return (f'{{"agent_id": "{agent}", "interval_id": {t}, "price_aud_per_mwh": {price}, '
            f'"power_mw": {power}, "sequence": {sequence}, "epoch": "{epoch}"}}').encode()


def test_hostile_bids_are_refused_and_the_real_ones_count(tmp_path) -> None:
    """Before each real bid, from the same publisher (so they arrive first): a negative
    sequence (it raised KeyError in the emulator before the first valid bid), a sequence
    of 10^30 and one from an earlier interval (either made every later real bid stale),
    bids of 1e308 MW or $/MWh (they passed the gate, closed it, and counted as
    violations after the shield), and agent ids of 100 KB and 10 MB (echoed back in full).
    The market survives; every one is a counted, named rejection, except the 10 MB one,
    which the market's Zenoh session drops before reassembling it (over its 64 KiB); no
    report is longer than a short prefix; every interval clears the real bid."""
    cfg = write_config(tmp_path, end="2018-06-02T06:00:00",
                       clock={"gate_timeout_s": 5.0, "start_timeout_s": 30.0})
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg),
                "--out", str(tmp_path / "out"), "--no-figures", "--listen", ep)
    real: list[float] = []
    with open_session(ZenohConfig(connect=(ep,))) as session:
        states: queue.Queue = queue.Queue()
        reports: queue.Queue = queue.Queue()
        session.declare_subscriber(KEYS.state, lambda s: states.put(s.payload.to_bytes()))
        session.declare_subscriber(KEYS.errors,
                                   lambda s: reports.put(s.payload.to_bytes()))
        pub = session.declare_publisher(KEYS.bid("battery"), **QOS["bid"].publisher_kwargs())
        wait_market(session)
        token = session.liveliness().declare_token(KEYS.alive("bidder", "battery"))
        for _ in range(INTERVALS):
            st = decode(states.get(timeout=30), MarketState)
            t, e = st.interval_id, st.epoch
            hostile = [
                _raw_bid(t, e, sequence=-1),
                _raw_bid(t, e, sequence="1" + "0" * 30),
                _raw_bid(t, e, sequence=t * 1000 + 999, price="1e308"),
                _raw_bid(t, e, sequence=t * 1000 + 999, power="1e308"),
                _raw_bid(t, e, sequence=t * 1000 + 999, power="-1e308"),
                _raw_bid(t, e, sequence=t * 1000 + 999, agent="x" * 100_000),  # read: oversize
                _raw_bid(t, e, sequence=t * 1000 + 999, agent="x" * 10_000_000),  # Zenoh drops
            ]
            if t > 0:
                hostile.append(_raw_bid(t, e, sequence=(t + 1) * 1000))  # next interval's
            for payload in hostile:
                pub.put(payload)
            power = -20.0 if t < 6 else 20.0  # charge, then discharge: always feasible
            real.append(power)
            pub.put(encode(Bid(agent_id="battery", interval_id=t,
                               price_aud_per_mwh=st.price_forecast_aud_per_mwh[0],
                               power_mw=power, sequence=t * 1000 + 1, epoch=e)))
        assert emu.wait(60) == 0, emu.output()
        token.undeclare()
        got = drain(reports)
    assert "Traceback" not in emu.output()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["complete"] is True and summary["violations_after_shield"] == 0
    svc = summary["service"]
    assert svc["intervals_without_bid"] == 0
    rejected = dict(svc["bids_rejected"])
    # The 10 MB ones: dropped by Zenoh before reassembly, or read as far as their size and
    # counted; neither has any effect.
    assert INTERVALS <= rejected.pop("oversize") <= 2 * INTERVALS
    assert rejected == {"decode": 2 * INTERVALS, "infeasible": 3 * INTERVALS,
                        "sequence_out_of_range": INTERVALS - 1}
    rows = read_rows(tmp_path / "out" / "intervals.csv")
    assert [float(r["bid_power_mw"]) for r in rows] == real
    # Rejections are answered up to the rate limit (the rest counted), and briefly.
    suppressed = svc["error_reports_suppressed"]
    assert 0 < len(got) <= svc["bids_rejected_total"] - suppressed
    assert max(len(p) for p in got) < 1_000
    kinds = {decode(p, ErrorReport).kind for p in got}
    assert kinds <= {"decode", "infeasible", "oversize", "sequence_out_of_range"}
    infeasible = [decode(p, ErrorReport).reason for p in got
                  if decode(p, ErrorReport).kind == "infeasible"]
    assert any("price_range" in r for r in infeasible)
    assert any("power_limit" in r for r in infeasible)


def test_a_bidder_of_another_battery_is_refused_and_two_bidders_are_reported(tmp_path) -> None:
    """A bidder started with another battery (3,000 MWh / 900 MW) than the market's got
    no warning while the shield dropped most of its bids: now every bid it sends is a
    named rejection that says both batteries. Two bidders on one agent are reported."""
    import msgspec

    from foundation.config import ScenarioConfig

    cfg = write_config(tmp_path, end="2018-06-02T12:00:00",
                       clock={"gate_timeout_s": 0.5})  # 25 intervals
    raw = msgspec.yaml.decode(cfg.read_bytes())
    raw["battery"].update(energy_capacity_mwh=3000.0, max_discharge_mw=900.0,
                          max_charge_mw=900.0)
    other = tmp_path / "other-battery.yaml"
    other.write_bytes(msgspec.yaml.encode(raw))
    msgspec.yaml.decode(other.read_bytes(), type=ScenarioConfig)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out"), "--no-figures", "--listen", ep)
    wrong = start("wrong", tmp_path, "bidder", "--config", str(other), "--connect", ep,
                  "--exit-on-finish", "--no-market-s", "300")
    assert emu.wait(120) == 0, emu.output()
    assert wrong.wait(60) == 0, wrong.output()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    rejected = summary["service"]["bids_rejected"]
    assert rejected == {"participant_mismatch": summary["service"]["bids_received"]} \
        and rejected["participant_mismatch"] >= 20
    assert summary["service"]["intervals_without_bid"] == summary["intervals"]
    assert "3000MWh/900MW/900MW" in wrong.output() and "1029MWh/300MW/300MW" in wrong.output()
    assert "participant_mismatch" in wrong.output()

    # Both bidders up before the market starts; real time (0.2 s an interval), so that
    # both are connected while it runs, however loaded the machine.
    ep2 = f"tcp/127.0.0.1:{free_tcp_port()}"
    own = f"tcp/127.0.0.1:{free_tcp_port()}"
    patient = ("--exit-on-finish", "--no-market-s", "300")
    one = start("one", tmp_path, "bidder", "--config", str(cfg), "--connect", ep2,
                "--listen", own, *patient)
    two = start("two", tmp_path, "bidder", "--config", str(cfg), "--connect", ep2,
                "--connect", own, *patient)
    for b in (one, two):
        wait_for(lambda b=b: "bidder battery up" in b.output(), 120, f"bidder {b.name}")
    emu = start("emulator2", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out2"), "--no-figures", "--listen", ep2,
                "--clock", "realtime", "--speed", str(1800 / 0.2))
    assert emu.wait(120) == 0, emu.output()
    assert one.wait(60) == 0, one.output()
    assert two.wait(60) == 0, two.output()
    summary = json.loads((tmp_path / "out2" / "summary.json").read_text())
    assert summary["service"]["duplicate_bidder_intervals"] > 0
    assert "two bidder processes bid as battery" in emu.output()
    # The first process whose bid counted keeps the agent: the other's every bid is a
    # named refusal, and intervals.csv says whose bid counted (always the first's).
    service = summary["service"]
    assert len(service["bidder_processes"]) == 1, service
    refused = service["bids_rejected"].get("second_bidder", 0)
    assert refused >= 20, service["bids_rejected"]
    rows = read_rows(tmp_path / "out2" / "intervals.csv")
    assert {r["bidder"] for r in rows if r["bid_price_aud_per_mwh"] != ""} == {"1"}
    assert "second_bidder" in one.output() + two.output()
