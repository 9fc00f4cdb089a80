"""The services across real network boundaries: the router, the emulator and the bidder
each in a network namespace of its own, joined by virtual Ethernet links with addresses
of their own (no route between the emulator's and the bidder's), through the
access-control router. Needs root (network namespaces); skipped otherwise."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess

import pytest

from tests.services.helpers import simulate_csv, start, wait_for, write_config
from tests.services.test_access_control import ZENOH_DIR as ZENOH
from tests.services.test_access_control import _password_file


def _ip(*args: str) -> str:
    return subprocess.run(["ip", *args], check=True, capture_output=True, text=True).stdout


def _can_make_namespaces() -> str:
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    probe = f"pmprobe{secrets.token_hex(3)}"
    try:
        _ip("netns", "add", probe)
    except subprocess.CalledProcessError as exc:
        return f"cannot create a network namespace here: {exc.stderr.strip()}"
    _ip("netns", "del", probe)
    return ""


WHY_NOT = _can_make_namespaces()


@pytest.fixture
def three_hosts():
    """Namespaces router, market and battery: router--market on 10.77.1.0/24, router--
    battery on 10.77.2.0/24, no forwarding, so market and battery reach only the router."""
    tag = secrets.token_hex(2)
    ns = {role: f"pm-{role}-{tag}" for role in ("router", "market", "battery")}
    try:
        for name in ns.values():
            _ip("netns", "add", name)
            _ip("-n", name, "link", "set", "lo", "up")
        for i, role in ((1, "market"), (2, "battery")):
            a, b = f"pmr{i}{tag}", f"pm{role[0]}{i}{tag}"
            _ip("link", "add", a, "type", "veth", "peer", "name", b)
            _ip("link", "set", a, "netns", ns["router"])
            _ip("link", "set", b, "netns", ns[role])
            _ip("-n", ns["router"], "addr", "add", f"10.77.{i}.1/24", "dev", a)
            _ip("-n", ns[role], "addr", "add", f"10.77.{i}.2/24", "dev", b)
            _ip("-n", ns["router"], "link", "set", a, "up")
            _ip("-n", ns[role], "link", "set", b, "up")
        yield ns
    finally:
        for name in ns.values():
            subprocess.run(["ip", "netns", "del", name], capture_output=True)


@pytest.mark.skipif(bool(WHY_NOT), reason=WHY_NOT or "runs")
def test_the_loop_across_three_network_namespaces(tmp_path, three_hosts) -> None:
    ns = three_hosts
    # The market's host has no route to the battery's: only the router joins them.
    assert "10.77.2." not in _ip("-n", ns["market"], "route")
    assert "10.77.1." not in _ip("-n", ns["battery"], "route")
    cfg = write_config(tmp_path, end="2018-06-04T00:00:00")  # 97 intervals
    router = start("router", tmp_path, "router", "--listen", "tcp/10.77.1.1:7447",
                   "--listen", "tcp/10.77.2.1:7447",
                   "--zenoh-config", str(ZENOH / "router-acl.json5"),
                   "--credentials", str(ZENOH / "credentials.txt"), netns=ns["router"])
    try:
        wait_for(lambda: "router listening" in router.output(), 30, "the router")
        emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                    str(tmp_path / "out"), "--no-figures", "--mode", "client", "--connect",
                    "tcp/10.77.1.1:7447", "--user", "emulator", "--password-file",
                    str(_password_file(tmp_path, "emulator")), netns=ns["market"])
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--exit-on-finish",
                       "--mode", "client", "--connect", "tcp/10.77.2.1:7447", "--user",
                       "bidder-battery", "--password-file",
                       str(_password_file(tmp_path, "bidder-battery")), netns=ns["battery"])
        try:
            assert emu.wait(180) == 0, emu.output()[-3000:]
            assert bidder.wait(60) == 0, bidder.output()[-3000:]
        finally:
            for p in (emu, bidder):
                p.stop()
    finally:
        router.stop()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["intervals"] == 97 and summary["service"]["intervals_without_bid"] == 0
    assert summary["service"]["bids_rejected_total"] == 0
    assert (tmp_path / "out" / "intervals.csv").read_text() == \
        simulate_csv(cfg, tmp_path / "sim")
