"""The shipped Zenoh router config: authentication, and per-agent publish rights."""

from __future__ import annotations

import json
import queue
import re
import threading

import pytest

from gateway.keys import Keys
from gateway.messages import Bid, MarketState, RecapBatch, decode, encode
from gateway.session import QOS, SessionError, ZenohConfig, free_tcp_port, open_session
from tests.conftest import REPO
from tests.services.helpers import simulate_csv, start, wait_for, write_config

ZENOH_DIR = REPO / "configs" / "zenoh"
KEYS = Keys()


def _creds() -> dict[str, str]:
    return dict(line.split(":", 1) for line in
                (ZENOH_DIR / "credentials.txt").read_text().split())


def _password_file(tmp_path, user: str):
    """The user's password in a file (a password on the command line shows in `ps`)."""
    path = tmp_path / f"{user}.password"
    path.write_text(_creds()[user] + "\n")
    return path


def _learned_loop(router_ep: str, tmp_path, cfg, *trainer_args: str):
    """Emulator, trainer and bidder of ``supervised_ac``, each a client of the router as
    its own user."""
    client = ["--mode", "client", "--connect", router_ep]

    def user(name: str) -> list[str]:
        return ["--user", name, "--password-file", str(_password_file(tmp_path, name))]

    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out"), "--no-figures", "--controller", "supervised_ac",
                *client, *user("emulator"))
    trainer = start("trainer", tmp_path, "trainer", "--config", str(cfg), *client,
                    *user("trainer-battery"), *trainer_args)
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--controller",
                   "supervised_ac", "--exit-on-finish", *client, *user("bidder-battery"))
    return emu, trainer, bidder


@pytest.fixture
def acl_router(tmp_path):
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = start("router", tmp_path, "router", "--listen", ep,
                   "--zenoh-config", str(ZENOH_DIR / "router-acl.json5"),
                   "--credentials", str(ZENOH_DIR / "credentials.txt"))
    wait_for(lambda: "router listening" in router.output(), 30, "the router")
    yield ep
    router.stop()


def _client(ep: str, user: str | None, password: str | None = None) -> ZenohConfig:
    if user is None:
        return ZenohConfig(mode="client", connect=(ep,))
    return ZenohConfig(mode="client", connect=(ep,), user=user,
                       password=password if password is not None else _creds()[user])


@pytest.mark.parametrize("user, password", [(None, None), ("bidder-battery", "wrong"),
                                            ("nobody", "x")])
def test_no_session_without_valid_credentials(acl_router, user, password) -> None:
    """Refused, and the reason tells a refusal from an address where nothing listens."""
    says = ("does it need credentials" if user is None else "wrong user or password")
    with pytest.raises(SessionError, match=f"cannot open.*refused this session: {says}"):
        with open_session(_client(acl_router, user, password)):
            pass
    nowhere = f"tcp/127.0.0.1:{free_tcp_port()}"
    with pytest.raises(SessionError, match=f"nothing listens at {nowhere}"):
        with open_session(_client(nowhere, user, password)):
            pass


def test_only_the_agents_bidder_gets_a_bid_accepted(acl_router, tmp_path) -> None:
    """An authenticated intruder (the viewer's credentials) answers every market state
    with a bid on agent battery's key before the real bidder can, and forges what only
    the router can stop (nothing in the messages tells them from the real ones): a state
    three intervals ahead within the span with its telemetry, and a "finished" status.
    The router drops them all: the market never saw a foreign bid, the bidder never a
    forged market message, and the run equals the in-process one."""
    cfg = write_config(tmp_path, end="2018-06-04T00:00:00")  # 97 intervals
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out"), "--no-figures", "--mode", "client", "--connect",
                acl_router, "--user", "emulator", "--password-file",
                str(_password_file(tmp_path, "emulator")))
    with open_session(_client(acl_router, "viewer")) as session:
        states: queue.Queue = queue.Queue()
        session.declare_subscriber(KEYS.state, lambda s: states.put(s.payload.to_bytes()))
        pub = session.declare_publisher(KEYS.bid("battery"), **QOS["bid"].publisher_kwargs())
        market = {k: session.declare_publisher(k, **QOS["market"].publisher_kwargs())
                  for k in (KEYS.state, KEYS.status, KEYS.telemetry("battery"))}
        done = threading.Event()
        forged = [0]

        def forge() -> None:
            from datetime import datetime, timedelta

            import msgspec

            from gateway.messages import MarketStatus, Telemetry

            while not done.is_set():
                try:
                    st = decode(states.get(timeout=0.1), MarketState)
                except queue.Empty:
                    continue
                pub.put(encode(Bid(agent_id="battery", interval_id=st.interval_id,
                                   price_aud_per_mwh=st.price_cap_aud_per_mwh, power_mw=-300.0,
                                   sequence=st.interval_id * 1000 + 999, epoch=st.epoch)))
                if st.interval_id < 90:
                    ahead = st.interval_id + 3
                    end = datetime.fromisoformat(st.interval_end) + timedelta(minutes=90)
                    market[KEYS.telemetry("battery")].put(encode(Telemetry(
                        agent_id="battery", interval_id=ahead - 1, soe_mwh=1000.0,
                        soe_min_mwh=0.0, soe_max_mwh=1029.0, max_discharge_mw=300.0,
                        max_charge_mw=300.0, epoch=st.epoch)))
                    market[KEYS.state].put(encode(msgspec.structs.replace(
                        st, interval_id=ahead, interval_end=end.isoformat())))
                    market[KEYS.status].put(encode(MarketStatus(
                        market_id=st.market_id, epoch=st.epoch, status="finished",
                        next_interval_id=97, intervals=97)))
                forged[0] += 1

        worker = threading.Thread(target=forge, daemon=True)
        worker.start()
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--exit-on-finish",
                       "--mode", "client", "--connect", acl_router, "--user", "bidder-battery",
                       "--password-file", str(_password_file(tmp_path, "bidder-battery")))
        assert emu.wait(120) == 0, emu.output()
        assert bidder.wait(30) == 0, bidder.output()
        done.set()
        worker.join(5)
    assert forged[0] >= 96  # the viewer may read the market: it did, and tried every time
    assert "97 bids sent over 1 epoch(s)" in bidder.output(), bidder.output()
    assert "bad input {}" in bidder.output(), bidder.output()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["service"]["bids_received"] == 97  # the real bidder's, nothing else
    assert summary["service"]["bids_rejected_total"] == 0
    assert (tmp_path / "out" / "intervals.csv").read_text() == \
        simulate_csv(cfg, tmp_path / "sim")


def test_without_acl_the_forged_bids_would_count(tmp_path) -> None:
    """The control for the test above: through a router without access control the same
    forger does reach the market (so the test above can fail)."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = start("router", tmp_path, "router", "--listen", ep)
    try:
        wait_for(lambda: "router listening" in router.output(), 30, "the router")
        cfg = write_config(tmp_path, end="2018-06-02T03:00:00",  # 7 intervals
                           clock={"gate_timeout_s": 0.5, "start_timeout_s": 0.0})
        with open_session(ZenohConfig(mode="client", connect=(ep,))) as session:
            states: queue.Queue = queue.Queue()
            session.declare_subscriber(KEYS.state, lambda s: states.put(s.payload.to_bytes()))
            pub = session.declare_publisher(KEYS.bid("battery"), **QOS["bid"].publisher_kwargs())
            emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                        str(tmp_path / "out"), "--no-figures", "--mode", "client",
                        "--connect", ep)
            for _ in range(7):
                st = decode(states.get(timeout=30), MarketState)
                pub.put(encode(Bid(agent_id="battery", interval_id=st.interval_id,
                                   price_aud_per_mwh=st.price_cap_aud_per_mwh, power_mw=-300.0,
                                   sequence=st.interval_id * 1000, epoch=st.epoch)))
            assert emu.wait(60) == 0, emu.output()
    finally:
        router.stop()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["service"]["bids_received"] == 7
    assert summary["intervals_charging"] > 0


def test_the_learned_loop_and_the_view_keys_pass_the_router(acl_router, tmp_path) -> None:
    """Emulator, learned bidder and trainer, each as its own user through the router:
    every key each one publishes is its role's (the trainer's actions and
    acknowledgements too, the market's recap and merit order to a viewer), so the strict
    run equals the in-process one and every transition is acknowledged."""
    from tests.services.helpers import simulate_csv_controller

    cfg = write_config(tmp_path, end="2018-06-03T00:00:00")  # 49 intervals
    with open_session(_client(acl_router, "viewer")) as session:
        seen: queue.Queue = queue.Queue()
        for key in (KEYS.recap, KEYS.merit_order):
            session.declare_subscriber(key, lambda s: seen.put((str(s.key_expr),
                                                                s.payload.to_bytes())))
        emu, trainer, bidder = _learned_loop(acl_router, tmp_path, cfg)
        assert emu.wait(120) == 0, emu.output()
        assert bidder.wait(60) == 0, bidder.output()
        trainer.stop()
        keys = []
        while not seen.empty():
            keys.append(seen.get())
    out = bidder.output()
    assert "48 transitions sent (48 acknowledged" in out, out
    assert int(re.search(r"(\d+) acts on the trainer's action", out).group(1)) > 0, out
    recapped = [r.state.interval_id for key, p in keys if key == KEYS.recap
                for r in decode(p, RecapBatch).recaps]
    assert recapped == list(range(49))
    # (a watchers' key may drop under load, by its QoS; here nearly all of the 49 arrive)
    assert sum(key == KEYS.merit_order for key, _ in keys) > 40
    assert (tmp_path / "out" / "intervals.csv").read_text() == \
        simulate_csv_controller(cfg, tmp_path / "sim", "supervised_ac")


def test_a_strict_bidder_that_gets_no_actions_asks_for_the_weights(tmp_path) -> None:
    """A router that lets the trainer publish everything but its actions: the strict
    bidder, with no action and the weights published only every 10th version (as
    ``pricemaker run`` has them), asks the trainer for its current weights, which the
    trainer encodes on demand; the run still equals the in-process one bit for bit."""
    from tests.services.helpers import simulate_csv_controller

    acl = (ZENOH_DIR / "router-acl.json5").read_text()
    no_actions = acl.replace(', "pm/agent/battery/action"', "")
    assert no_actions != acl
    (tmp_path / "router-no-actions.json5").write_text(no_actions)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = start("router", tmp_path, "router", "--listen", ep, "--zenoh-config",
                   str(tmp_path / "router-no-actions.json5"),
                   "--credentials", str(ZENOH_DIR / "credentials.txt"))
    try:
        wait_for(lambda: "router listening" in router.output(), 30, "the router")
        cfg = write_config(tmp_path, end="2018-06-02T08:00:00")  # 17 intervals
        emu, trainer, bidder = _learned_loop(ep, tmp_path, cfg, "--publish-every", "10")
        assert emu.wait(180) == 0, emu.output()
        assert bidder.wait(60) == 0, bidder.output()
        trainer.stop()
    finally:
        router.stop()
    out = bidder.output()
    def count(what: str) -> int:
        return int(re.search(rf"(\d+) {what}", out).group(1))

    assert count("acts on the trainer's action") == 0, out
    # Nothing answers an ActionQuery through this router (the trainer may not declare the
    # queryable): the bidder saw that before its first act, did not ask, and loaded torch
    # then to run the actor itself.
    assert "(0 asked for)" in out and "torch loaded" in out, out
    # 16 acts await the weights of the transition just sent: one of them is published
    # (version 10), the others are asked for.
    assert count("queries") >= 15 and count("timeouts") == 0, out
    assert (tmp_path / "out" / "intervals.csv").read_text() == \
        simulate_csv_controller(cfg, tmp_path / "sim", "supervised_ac")
