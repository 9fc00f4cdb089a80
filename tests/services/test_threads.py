"""Each service's Zenoh threads, read from the running processes (``/proc``): the market
keeps Zenoh's own pools, the bidder takes two threads (``gateway.session.open_session``)."""

from __future__ import annotations

from pathlib import Path

from gateway.session import free_tcp_port
from tests.services.helpers import start, wait_for, write_config

_POOLS = {"rx", "tx", "acc", "net", "app"}


def _pools(pid: int) -> dict[str, int]:
    """Zenoh's threads of a process by pool (Zenoh names them rx-0, tx-0, app-0, ...)."""
    counts: dict[str, int] = {}
    for comm in Path(f"/proc/{pid}/task").glob("*/comm"):
        try:
            pool = comm.read_text().strip().split("-")[0]
        except OSError:  # the thread ended while it was read
            continue
        if pool in _POOLS:
            counts[pool] = counts.get(pool, 0) + 1
    return counts


def test_the_market_keeps_zenohs_pools_and_the_bidder_takes_two_threads(tmp_path) -> None:
    # Real time at 3,600 times the market's clock: half a second an interval, so both
    # run long enough to be looked at; stopped once they are.
    cfg = write_config(tmp_path, end="2018-06-02T00:00:00",
                       clock={"mode": "realtime", "speed": 3600.0})
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out"), "--no-figures", "--listen", ep)
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep)
    try:
        # Once linked, each side has its receiving and sending threads running.
        wait_for(lambda: "tx" in _pools(bidder.popen.pid) and "rx" in _pools(emu.popen.pid)
                 and "tx" in _pools(emu.popen.pid), 60,
                 f"both linked; emulator {_pools(emu.popen.pid)}, "
                 f"bidder {_pools(bidder.popen.pid)}")
        market, battery = _pools(emu.popen.pid), _pools(bidder.popen.pid)
        assert market.get("rx", 0) == 2, market  # Zenoh's two receiving workers
        assert set(battery) == {"app", "tx"} and battery["tx"] == 1, battery
        assert emu.popen.poll() is None and bidder.popen.poll() is None
    finally:
        for s in (bidder, emu):
            s.stop()
