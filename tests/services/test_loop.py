"""The distributed loop with real processes on loopback: it equals the in-process run,
survives its bidder and its emulator being killed, and ignores garbage."""

from __future__ import annotations

import json
import math
import re
import threading
import time

import pytest

from gateway.keys import Keys
from gateway.messages import Bid, Dispatch, MarketState, encode
from gateway.session import QOS, ZenohConfig, free_tcp_port, open_session
from tests.services.helpers import (
    Observer,
    as_at_a_terminal,
    drain,
    read_rows,
    simulate_csv,
    start,
    wait_for,
    wait_market,
    write_config,
)

KEYS = Keys()


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def test_run_command_equals_in_process_run(tmp_path) -> None:
    """`pricemaker run` (emulator and bidder processes) writes the same intervals.csv as
    `pricemaker simulate`, bit for bit, and the summary in the same format."""
    cfg = write_config(tmp_path, end="2018-06-08T00:00:00")  # 289 intervals
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "mpc",
                "--out", str(tmp_path / "run"), "--no-figures")
    assert run.wait(120) == 0, run.output()
    expected = simulate_csv(cfg, tmp_path / "sim")
    assert (tmp_path / "run" / "mpc" / "intervals.csv").read_text() == expected
    summary = json.loads((tmp_path / "run" / "mpc" / "summary.json").read_text())
    simulated = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert summary["intervals"] == 289 and summary["complete"] is True
    for key in simulated:
        if key not in ("wall_time_s", "versions"):
            assert summary[key] == simulated[key], key
    svc = summary["service"]
    assert svc["bids_received"] == 289 and svc["bids_rejected_total"] == 0
    assert svc["intervals_without_bid"] == 0
    assert svc["state_to_bid_ms"]["n"] == 289
    comparison = json.loads((tmp_path / "run" / "comparison.json").read_text())
    oracle = comparison["oracle"]["revenue_per_day_aud"]
    assert comparison["mpc"]["revenue_per_day_aud"] == summary["revenue_per_day_aud"]
    # A ratio to a revenue that is not positive is not given (the MPC's first days here
    # can lose money: it starts empty).
    mine = summary["revenue_per_day_aud"]
    assert comparison["mpc"]["ratio_to_mpc"] == (1.0 if mine > 0 else None)
    assert comparison["mpc"]["ratio_to_oracle"] == summary["revenue_per_day_aud"] / oracle < 1.0
    assert "| revenue per day (AUD) |" in (tmp_path / "run" / "report.md").read_text()
    assert (tmp_path / "run" / "figures" / "cumulative_revenue.png").stat().st_size > 1000


def test_loop_through_a_router(tmp_path) -> None:
    """Both services as clients of a separate Zenoh router process: same result."""
    cfg = write_config(tmp_path, end="2018-06-05T00:00:00")  # 145 intervals
    ep = _endpoint()
    router = start("router", tmp_path, "router", "--listen", ep)
    try:
        wait_for(lambda: "router listening" in router.output(), 30, "the router")
        client = ["--mode", "client", "--connect", ep]
        emu = start("emulator", tmp_path, "emulator", "--config", str(cfg),
                    "--out", str(tmp_path / "out"), "--no-figures", *client)
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--exit-on-finish",
                       *client)
        assert emu.wait(120) == 0, emu.output()
        assert bidder.wait(30) == 0, bidder.output()
    finally:
        router.stop()
    assert (tmp_path / "out" / "intervals.csv").read_text() == \
        simulate_csv(cfg, tmp_path / "sim")


def test_bidder_killed_and_restarted(tmp_path) -> None:
    """kill -9 the bidder mid-run: the emulator records the missed intervals as no bid and
    goes on; a new bidder resumes; every dispatch the market announced as accepted is in
    intervals.csv."""
    cfg = write_config(tmp_path, end="2018-06-22T00:00:00",  # 961 intervals
                       clock={"gate_timeout_s": 0.2})
    ep = _endpoint()
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg),
                "--out", str(tmp_path / "out"), "--no-figures", "--listen", ep)
    with open_session(ZenohConfig(connect=(ep,))) as session:
        dispatches = Observer(session).watch(KEYS.dispatch("battery"), Dispatch)
        seen: list[Dispatch] = []

        def count(pred) -> int:
            seen.extend(drain(dispatches))
            return sum(1 for d in seen if pred(d))

        assert wait_market(session).status == "waiting"
        bidder = start("bidder1", tmp_path, "bidder", "--config", str(cfg), "--connect", ep)
        wait_for(lambda: count(lambda d: d.accepted) >= 60, 60, "60 accepted bids")
        bidder.kill9()
        wait_for(lambda: count(lambda d: d.reason == "no bid") >= 5, 30,
                 "5 intervals without a bid")
        killed_at = max(d.interval_id for d in seen)
        bidder2 = start("bidder2", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                        "--exit-on-finish")
        assert emu.wait(120) == 0, emu.output()
        assert bidder2.wait(30) == 0, bidder2.output()
        time.sleep(0.2)
        count(lambda d: True)
    rows = read_rows(tmp_path / "out" / "intervals.csv")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert len(rows) == 961 and summary["complete"] is True
    no_bid = [i for i, r in enumerate(rows) if r["bid_price_aud_per_mwh"] == ""]
    assert summary["service"]["intervals_without_bid"] == len(no_bid) >= 5
    assert no_bid[0] > 50 and all(r["bid_price_aud_per_mwh"] != "" for r in rows[-20:]), \
        "the restarted bidder did not resume"
    assert any(i >= killed_at for i in no_bid)
    # Whose bid counted: the first process's until the kill, the restarted one's after.
    bidders = [r["bidder"] for r in rows if r["bid_price_aud_per_mwh"] != ""]
    assert set(bidders[:50]) == {"1"} and set(bidders[-20:]) == {"2"}
    assert bidders == sorted(bidders)
    accepted = {d.interval_id: d for d in seen if d.accepted}
    assert len(accepted) == len(rows) - len(no_bid)
    for i, d in accepted.items():
        assert rows[i]["bid_price_aud_per_mwh"] != ""
        assert float(rows[i]["dispatched_power_mw"]) == d.dispatched_power_mw
    assert "Traceback" not in emu.output() + bidder2.output()


def test_emulator_restarted(tmp_path) -> None:
    """Kill the emulator mid-run and start a new one: the bidder notices the new epoch,
    starts afresh, and the new run equals the in-process run bit for bit."""
    cfg = write_config(tmp_path, end="2018-06-12T00:00:00")  # 481 intervals
    ep = _endpoint()
    first = start("emulator1", tmp_path, "emulator", "--config", str(cfg),
                  "--out", str(tmp_path / "first"), "--no-figures", "--listen", ep)
    with open_session(ZenohConfig(connect=(ep,))) as session:
        dispatches = Observer(session).watch(KEYS.dispatch("battery"), Dispatch)
        assert wait_market(session).status == "waiting"
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                       "--exit-on-finish")
        seen: list[Dispatch] = []
        wait_for(lambda: seen.extend(drain(dispatches)) or len(seen) >= 80, 60, "80 intervals")
        first.kill9()
        second = start("emulator2", tmp_path, "emulator", "--config", str(cfg),
                       "--out", str(tmp_path / "second"), "--no-figures", "--listen", ep)
        assert second.wait(120) == 0, second.output()
        assert bidder.wait(30) == 0, bidder.output()
    assert not (tmp_path / "first" / "intervals.csv").exists()
    assert (tmp_path / "second" / "intervals.csv").read_text() == \
        simulate_csv(cfg, tmp_path / "sim")
    assert "new market epoch" in bidder.output()
    assert "2 epoch(s)" in bidder.output()


def _bid_json(**fields) -> bytes:
    base = {"agent_id": "battery", "interval_id": 0, "price_aud_per_mwh": 50.0, "power_mw": 10.0}
    base.update(fields)
    return json.dumps(base).encode()


def test_garbage_and_duplicates_have_no_effect(tmp_path) -> None:
    """A garbage publisher on the bid keys and a duplicator of the real bids beside a real
    bidder: every bad sample is rejected with its reason and counted, nothing crashes,
    and the run equals the in-process one."""
    cfg = write_config(tmp_path, end="2018-06-05T00:00:00")  # 145 intervals
    ep = _endpoint()
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg),
                "--out", str(tmp_path / "out"), "--no-figures", "--listen", ep)
    # Peers do not route for each other: the bidder connects to this session too, so that
    # it sees (and duplicates) the real bids.
    own = _endpoint()
    with open_session(ZenohConfig(connect=(ep,), listen=(own,))) as session:
        import queue

        from gateway.messages import decode

        work: queue.Queue = queue.Queue()
        # Set when the market's last state reaches us: a sample sent after it may reach the
        # market after it has finished, whichever state the (possibly lagging) garbage
        # publisher is answering.
        final_seen = threading.Event()

        def on_state(sample) -> None:
            payload = sample.payload.to_bytes()
            try:
                if decode(payload, MarketState).interval_id == 144:
                    final_seen.set()
            except Exception:  # the garbage thread decodes again and fails loudly
                pass
            work.put(("state", payload))

        session.declare_subscriber(KEYS.state, on_state)
        session.declare_subscriber(KEYS.bid("battery"),
                                   lambda s: work.put(("bid", s.payload.to_bytes())))
        ours = session.declare_publisher(KEYS.bid("battery"), **QOS["bid"].publisher_kwargs())
        intruder = session.declare_publisher(KEYS.bid("intruder"), **QOS["bid"].publisher_kwargs())
        sent: dict[str, int] = {}
        duplicated: set[bytes] = set()
        done = threading.Event()

        last: dict[str, int] = dict.fromkeys(("decode", "agent_mismatch", "unknown_agent",
                                              "wrong_epoch", "future_interval", "past_interval",
                                              "duplicate"), 0)

        def send(kind: str, pub, payload: bytes) -> None:
            final = final_seen.is_set()  # read before the put: errs towards "may be late"
            pub.put(payload)
            sent[kind] = sent.get(kind, 0) + 1
            if final:
                last[kind] += 1

        def garbage() -> None:
            while not done.is_set():
                try:
                    what, payload = work.get(timeout=0.1)
                except queue.Empty:
                    continue
                if what == "bid":  # duplicate each real bid once (ours come back here too)
                    if b'"info":{' in payload and payload not in duplicated:
                        duplicated.add(payload)
                        send("duplicate", ours, payload)
                    continue
                st = decode(payload, MarketState)
                t, e = st.interval_id, st.epoch
                send("decode", ours, b"\xff\x00 not json")
                send("decode", ours, b'{"agent_id": "battery"}')
                send("decode", ours, _bid_json(interval_id=t, epoch=e, extra_field=1))
                send("agent_mismatch", ours, _bid_json(agent_id="other", interval_id=t, epoch=e))
                send("unknown_agent", intruder, _bid_json(agent_id="intruder", interval_id=t,
                                                          epoch=e))
                send("wrong_epoch", ours, _bid_json(interval_id=t, epoch="not-this-one"))
                send("future_interval", ours, _bid_json(interval_id=t + 3, epoch=e))
                if t >= 2:
                    send("past_interval", ours, _bid_json(interval_id=t - 2, epoch=e))

        worker = threading.Thread(target=garbage, daemon=True)
        worker.start()
        wait_market(session)
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                       "--connect", own, "--exit-on-finish")
        assert emu.wait(120) == 0, emu.output()
        assert bidder.wait(30) == 0, bidder.output()
        done.set()
        worker.join(5)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    rejected = summary["service"]["bids_rejected"]
    # Samples sent after the last gate may reach the market after it has finished: they
    # are the only ones allowed to go uncounted.
    for kind in ("decode", "agent_mismatch", "unknown_agent", "wrong_epoch"):
        assert sent[kind] - last[kind] <= rejected.get(kind, 0) <= sent[kind], (kind, rejected)
    # Which interval a bid is early or late for depends on how far the garbage publisher
    # lags the market (under load, by several intervals): a bid for interval t + 3 can
    # arrive when t + 3 is open (then its sequence number, 0, cannot be t + 3's:
    # sequence_out_of_range) or closed. Their total is exact; a duplicate arrives after its
    # bid's gate has closed, or while it is open (then its sequence repeats the bidder's).
    # One more may go uncounted: a sample sent just before the last state reached us can lose
    # the race with the bidder's last bid.
    timing = ("future_interval", "past_interval", "after_gate_closure", "stale_sequence",
              "repeated_sequence", "sequence_out_of_range")
    late = sum(rejected.get(kind, 0) for kind in timing)
    expected = sent["duplicate"] + sent["past_interval"] + sent["future_interval"]
    may_be_late = last["past_interval"] + last["future_interval"] + last["duplicate"]
    assert expected - may_be_late - 1 <= late <= expected, \
        json.dumps(rejected, sort_keys=True)  # whole: pytest would shorten the dict
    assert sent["duplicate"] == 145
    assert rejected.get("after_gate_closure", 0) + rejected.get("repeated_sequence", 0) > 0
    assert rejected.get("future_interval", 0) > 0
    assert summary["service"]["bids_rejected_total"] >= sum(sent.values()) - sum(last.values()) - 1
    assert (tmp_path / "out" / "intervals.csv").read_text() == \
        simulate_csv(cfg, tmp_path / "sim")
    assert "market rejections {'" in bidder.output()  # the bidder heard of its duplicates


def test_realtime_gate_keeps_the_last_valid_bid(tmp_path) -> None:
    """Real-time clock with a scripted bidder: several bids per interval, reordered and
    duplicated; the last valid one before gate closure counts, and a late bid misses."""
    # 9 intervals of 1 s: the four bids of an interval leave the moment its state arrives
    # and must all arrive before its gate closes. With 0.4 s one CI run (two test workers
    # on two cores) counted 7 repeats of 8, likely a stall of this test process at a
    # gate's end; every count is now printed when they differ.
    cfg = write_config(tmp_path, end="2018-06-02T04:00:00",
                       clock={"mode": "realtime", "speed": 1800 / 1.0})
    ep = _endpoint()
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg),
                "--out", str(tmp_path / "out"), "--no-figures", "--listen", ep)
    late_interval = 4
    with open_session(ZenohConfig(connect=(ep,))) as session:
        import queue

        states: queue.Queue = queue.Queue()
        session.declare_subscriber(KEYS.state, lambda s: states.put(s.payload.to_bytes()))
        pub = session.declare_publisher(KEYS.bid("battery"), **QOS["bid"].publisher_kwargs())
        token = session.liveliness().declare_token(KEYS.alive("bidder", "battery"))
        from gateway.messages import decode

        gates = []
        for _ in range(9):
            st = decode(states.get(timeout=30), MarketState)
            gates.append(st.gate_closure_unix_s)
            t, e = st.interval_id, st.epoch
            price = st.price_forecast_aud_per_mwh[0]

            def bid(seq: int, mw: float) -> bytes:
                return encode(Bid(agent_id="battery", interval_id=t, price_aud_per_mwh=price,
                                  power_mw=mw, sequence=t * 1000 + seq, epoch=e))

            if t == late_interval:
                time.sleep(max(0.0, st.gate_closure_unix_s - time.time()) + 0.05)
                pub.put(bid(1, -30.0))  # after the gate
                continue
            for payload in (bid(1, -30.0), bid(3, -40.0), bid(2, -50.0), bid(3, -40.0)):
                pub.put(payload)
        assert emu.wait(30) == 0, emu.output()
        token.undeclare()
    rows = read_rows(tmp_path / "out" / "intervals.csv")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert all(g is not None for g in gates)
    assert [float(r["bid_power_mw"]) for r in rows] == \
        [0.0 if i == late_interval else -40.0 for i in range(9)]
    rej = summary["service"]["bids_rejected"]
    assert summary["service"]["bids_received"] == 8 * 4 + 1, summary["service"]
    assert (rej.get("stale_sequence"), rej.get("repeated_sequence"),
            rej.get("after_gate_closure")) == (8, 8, 1), rej
    assert summary["service"]["intervals_without_bid"] == 1
    assert not math.isnan(summary["revenue_aud"])


@pytest.mark.parametrize("sig", ["term", "kill"])
def test_run_stops_both_services_when_one_fails(tmp_path, sig) -> None:
    """`pricemaker run` exits non-zero with the reason when its bidder dies, and leaves no
    process behind."""
    import os
    import signal

    cfg = write_config(tmp_path, end="2018-10-01T00:00:00", clock={"gate_timeout_s": 0.5})
    run = start("run", tmp_path, "run", "--config", str(cfg), "--out", str(tmp_path / "o"),
                "--no-figures")

    def children() -> dict[int, str]:
        out = {}
        for d in os.listdir("/proc"):
            if d.isdigit():
                try:
                    stat = open(f"/proc/{d}/stat").read()
                    cmd = open(f"/proc/{d}/cmdline", "rb").read().replace(b"\0", b" ").decode()
                except OSError:
                    continue
                if int(stat.rsplit(")", 1)[1].split()[1]) == run.popen.pid:
                    out[int(d)] = cmd
        return out

    # The emulator, the bidder and the live view (each once it has exec'd its own command:
    # between fork and exec a child still shows run's).
    def roles(c: dict[int, str]) -> list[str]:
        return sorted(w for cmd in c.values() for w in (" view ", " emulator ", " bidder ")
                      if w in cmd)

    kids = wait_for(lambda: (c := children()) and roles(c) == [" bidder ", " emulator ",
                                                               " view "] and c,
                    30, "three services")
    assert len(kids) == 3
    bidder = next(pid for pid, cmd in kids.items() if " bidder " in cmd)
    wait_for(lambda: "bidder battery is alive" in run.output(), 30, "the loop running")
    time.sleep(0.5)
    os.kill(bidder, signal.SIGKILL if sig == "kill" else signal.SIGTERM)
    rc = run.wait(60)
    if sig == "kill":
        assert rc == 1 and "the bidder exited with code -9" in run.output()
    else:  # stopped by a signal, it exits 128 + SIGTERM
        assert rc == 1 and "the bidder exited with code 143 before the run finished" in run.output()
    assert not children()
    for pid in kids:
        assert not os.path.exists(f"/proc/{pid}") or "Z" in open(f"/proc/{pid}/stat").read().split()[2]


def test_run_interrupted(tmp_path) -> None:
    """Ctrl-C (SIGINT to the process group) stops both services; the emulator writes what
    it cleared, marked incomplete; the command exits 130."""
    import os
    import signal
    import subprocess
    import sys

    from tests.conftest import REPO

    cfg = write_config(tmp_path, end="2018-10-01T00:00:00")
    log = (tmp_path / "run.log").open("wb")
    p = subprocess.Popen([sys.executable, "-m", "pricemaker.cli", "-v", "run", "--config",
                          str(cfg), "--out", str(tmp_path / "o"), "--no-figures"],
                         stdout=log, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True,
                         env=dict(os.environ, PYTHONPATH=str(REPO)),
                         preexec_fn=as_at_a_terminal)
    wait_for(lambda: "bidder battery is alive" in (tmp_path / "run.log").read_text(), 60,
             "the loop running")
    time.sleep(0.5)
    os.killpg(p.pid, signal.SIGINT)
    assert p.wait(60) == 130
    summary = json.loads((tmp_path / "o" / "mpc" / "summary.json").read_text())
    assert summary["complete"] is False and 0 < summary["intervals"] < 5809
    rows = read_rows(tmp_path / "o" / "mpc" / "intervals.csv")
    assert len(rows) == summary["intervals"]


def test_a_plan_slower_than_the_gate_is_a_warning_with_its_time(tmp_path) -> None:
    """A gate the plan cannot meet (here a lockstep gate of a millisecond; in the field a
    horizon of 2,016 intervals whose plan takes 30-90 s): the bidder warns once with the
    time its bid took, the horizon and the gate, and counts each late bid."""
    cfg = write_config(tmp_path, end="2018-06-02T06:00:00",  # 13 intervals
                       clock={"gate_timeout_s": 0.001})
    ep = _endpoint()
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                   "--exit-on-finish")
    wait_for(lambda: "bidder battery up" in bidder.output(), 120, "the bidder")
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out"), "--no-figures", "--listen", ep)
    assert emu.wait(120) == 0, emu.output()
    assert bidder.wait(60) == 0, bidder.output()
    out = bidder.output()
    assert out.count("it will miss the gate") == 1, out
    assert "(mpc.horizon 48)" in out and "the market's gate timeout of 0.001 s" in out, out
    late = int(re.search(r"bids sent \((\d+) after their gate closed\)", out).group(1))
    assert late >= 1, out
