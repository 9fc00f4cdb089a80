from __future__ import annotations

import json
import queue

import pytest

from gateway.session import (
    QOS,
    SessionError,
    ZenohConfig,
    free_tcp_port,
    open_session,
    zenoh_config,
)


def _json(zc, key: str):
    return json.loads(zc.get_json(key))


def test_default_is_a_loopback_peer_that_scouts_nothing() -> None:
    zc = zenoh_config(ZenohConfig())
    assert _json(zc, "mode") == "peer"
    assert _json(zc, "listen/endpoints") == []
    assert _json(zc, "connect/endpoints") == []
    assert _json(zc, "scouting/multicast/enabled") is False


def test_client_mode_credentials_and_lease() -> None:
    zc = zenoh_config(ZenohConfig(mode="client", connect=("tcp/10.0.0.2:7447",), user="u",
                                  password="p", lease_ms=1000))
    assert _json(zc, "mode") == "client"
    assert _json(zc, "connect/endpoints") == ["tcp/10.0.0.2:7447"]
    assert _json(zc, "transport/auth/usrpwd/user") == "u"
    assert _json(zc, "transport/link/tx/lease") == 1000


def test_bad_settings_are_refused_with_the_reason(tmp_path) -> None:
    with pytest.raises(ValueError, match="go together"):
        ZenohConfig(user="u")
    with pytest.raises(SessionError, match="does not exist"):
        zenoh_config(ZenohConfig(config_file=str(tmp_path / "nope.json5")))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(SessionError, match="bad.json5"):
        zenoh_config(ZenohConfig(config_file=str(bad)))
    with pytest.raises(SessionError, match="cannot open"):
        open_session(ZenohConfig(listen=("tcp/256.0.0.1:1",)))


def test_two_peers_on_loopback_exchange_a_sample() -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    got: queue.Queue = queue.Queue()
    with open_session(ZenohConfig(listen=(ep,))) as a, \
            open_session(ZenohConfig(connect=(ep,))) as b:
        a.declare_subscriber("pm/test/*", lambda s: got.put((str(s.key_expr),
                                                             s.payload.to_bytes())))
        pub = b.declare_publisher("pm/test/x", **QOS["market"].publisher_kwargs())
        for _ in range(100):  # until the subscription has reached b
            pub.put(b"{}")
            try:
                assert got.get(timeout=0.05) == ("pm/test/x", b"{}")
                break
            except queue.Empty:
                continue
        else:
            raise AssertionError("no sample crossed the loopback link")
