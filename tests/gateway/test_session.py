from __future__ import annotations

import json
import os
import queue
import subprocess
import sys

import msgspec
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


# A fresh process per case: Zenoh reads its runtime setting once per process.
_THREADS = """
import glob, json, os, queue, sys
from gateway.session import QOS, SessionError, ZenohConfig, free_tcp_port, open_session
ep = f"tcp/127.0.0.1:{free_tcp_port()}"
got = queue.Queue()
configured = None if sys.argv[1] == "none" else sys.argv[1]
service = sys.argv[2]  # the service's own choice, where the config makes none
try:
    with open_session(ZenohConfig(listen=(ep,), runtime=configured), runtime=service) as a, \\
            open_session(ZenohConfig(connect=(ep,), runtime=configured), runtime=service) as b:
        left = os.environ.get("ZENOH_RUNTIME")
        a.declare_subscriber("pm/test/x", lambda s: got.put(1))
        pub = b.declare_publisher("pm/test/x", **QOS["market"].publisher_kwargs())
        for _ in range(200):  # until a sample has crossed the link: its threads run
            pub.put(b"{}")
            try:
                got.get(timeout=0.05)
                break
            except queue.Empty:
                pass
        names = sorted(open(p).read().strip() for p in glob.glob("/proc/self/task/*/comm"))
        print(json.dumps({"threads": names, "env_after_open": left}))
except SessionError as exc:
    print(json.dumps({"error": str(exc)}))
"""


def _env_without_runtime() -> dict[str, str]:
    """This environment less any ZENOH_RUNTIME: the config and the code choose."""
    return {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}


def _zenoh_threads(runtime: str, env_runtime: str | None = None,
                   service: str = "two-threads") -> dict:
    env = _env_without_runtime()
    if env_runtime is not None:
        env["ZENOH_RUNTIME"] = env_runtime
    p = subprocess.run([sys.executable, "-c", _THREADS, runtime, service], env=env, text=True,
                       capture_output=True, timeout=60, check=True)
    out = json.loads(p.stdout.strip().splitlines()[-1])
    if "threads" in out:
        # Zenoh names its pools' threads rx-0, tx-0, acc-0, net-0, app-0, ...
        pools = {t.split("-")[0] for t in out["threads"]}
        out["pools"] = sorted(pools & {"rx", "tx", "acc", "net", "app"})
    return out


def test_two_threads_runtime_sends_on_one_and_does_the_rest_on_the_other() -> None:
    out = _zenoh_threads("two-threads")
    assert out["pools"] == ["app", "tx"], out["threads"]
    assert [t for t in out["threads"] if t.startswith("tx-")] == ["tx-0"]
    # Taken out of the environment after the first session: children read their own.
    assert out["env_after_open"] is None


def test_zenoh_default_runtime_keeps_zenohs_own_pools() -> None:
    out = _zenoh_threads("zenoh-default")
    assert {"rx", "tx", "app"} <= set(out["pools"]), out["threads"]


def test_without_a_configured_runtime_the_service_chooses() -> None:
    assert _zenoh_threads("none")["pools"] == ["app", "tx"]
    market = _zenoh_threads("none", service="zenoh-default")
    assert {"rx", "tx", "app"} <= set(market["pools"]), market["threads"]
    # A configured runtime wins over the service's choice.
    assert _zenoh_threads("two-threads", service="zenoh-default")["pools"] == ["app", "tx"]


def test_a_zenoh_runtime_in_the_environment_wins_over_the_config() -> None:
    out = _zenoh_threads("two-threads", env_runtime="()")  # () = Zenoh's own pools
    assert {"rx", "tx", "app"} <= set(out["pools"]), out["threads"]
    assert out["env_after_open"] == "()"


def test_a_malformed_zenoh_runtime_is_a_session_error_that_names_it() -> None:
    out = _zenoh_threads("two-threads", env_runtime="(rx: (handover: nowhere))")
    assert "ZENOH_RUNTIME" in out["error"] and "nowhere" in out["error"], out


def test_an_unknown_runtime_choice_is_refused() -> None:
    with pytest.raises(msgspec.ValidationError, match="runtime"):
        msgspec.convert({"runtime": "one-thread"}, ZenohConfig)


def test_a_later_session_that_asks_another_runtime_is_warned_it_cannot() -> None:
    script = """
import logging
from gateway.session import ZenohConfig, open_session
logging.basicConfig(level=logging.WARNING)
with open_session(ZenohConfig(runtime="two-threads")), \\
        open_session(ZenohConfig(runtime="zenoh-default")):
    pass
"""
    env = _env_without_runtime()
    p = subprocess.run([sys.executable, "-c", script], env=env, text=True,
                       capture_output=True, timeout=60, check=True)
    assert "a later session's runtime setting cannot change it" in p.stderr, p.stderr
