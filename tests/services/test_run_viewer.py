"""``pricemaker run --rerun serve-web`` starts one Rerun viewer for the run and stops it,
the whole process group, on every way the run can end: Ctrl-C after the run, SIGTERM
mid-run, and a SIGKILL of ``run`` itself (its children die with it). Nothing keeps the
ports."""

from __future__ import annotations

import os
import signal
import socket
import time

import pytest

from gateway.session import free_tcp_port
from tests.services.helpers import serves_http, start, wait_for, write_config


def _processes() -> dict[int, str]:
    out = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = open(f"/proc/{d}/cmdline", "rb").read().replace(b"\0", b" ").decode()
                state = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if state != "Z":
                out[int(d)] = cmd
    return out


def _viewers(web_port: int) -> list[int]:
    """Rerun processes serving the web viewer on ``web_port``."""
    return [pid for pid, cmd in _processes().items()
            if "--serve-web" in cmd and f"--web-viewer-port {web_port}" in cmd]


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


@pytest.mark.parametrize("how", ["ctrl-c after the run", "sigterm mid-run", "sigkill mid-run"])
def test_run_stops_the_viewer_it_started(tmp_path, how) -> None:
    mid_run = how != "ctrl-c after the run"
    # Mid-run cases: real time, ~0.1 s an interval, so the run is still going when stopped.
    clock = {"mode": "realtime", "speed": 18000.0} if mid_run else {}
    cfg = write_config(tmp_path, end="2018-06-04T00:00:00", clock=clock)
    web = free_tcp_port()
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "mpc",
                "--out", str(tmp_path / "o"), "--no-figures", "--no-report",
                "--rerun", "serve-web", str(web))
    try:
        wait_for(lambda: serves_http(web), 60, "the web viewer")
        viewers = _viewers(web)
        assert len(viewers) == 1, _processes()
        assert _listen_addresses(web) == {"127.0.0.1"}  # loopback: the default
        assert _listen_addresses(_grpc_port(web)) == {"127.0.0.1"}
        if mid_run:
            wait_for(lambda: "bidder battery is alive" in run.output(), 60, "the loop running")
            time.sleep(1.0)
            run.popen.send_signal(signal.SIGTERM if how == "sigterm mid-run" else signal.SIGKILL)
            rc = run.wait(60)
            assert rc == (143 if how == "sigterm mid-run" else -9)
        else:
            wait_for(lambda: "the viewer stays up" in run.output(), 120, "the run to finish")
            assert serves_http(web)  # still there to look at after the run
            run.popen.send_signal(signal.SIGINT)
            assert run.wait(60) == 130
        # The viewer, and every service of the loop, is gone; the port is free again.
        wait_for(lambda: not _viewers(web), 20, "the viewer to stop")
        wait_for(lambda: _port_free(web), 20, "the web port to be free")
        wait_for(lambda: not any(f"--config {cfg}" in cmd for cmd in _processes().values()),
                 20, "the services to stop")
    finally:
        run.stop()
        for pid in _viewers(web):
            os.kill(pid, signal.SIGKILL)


def _listen_addresses(port: int) -> set[str]:
    """The local addresses with a socket listening on ``port`` (``/proc/net/tcp*``)."""
    out = set()
    for name, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        for line in open(name).read().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:  # 0A: LISTEN
                raw = bytes.fromhex(addr)
                if width == 8:
                    out.add(socket.inet_ntop(socket.AF_INET, raw[::-1]))
                else:
                    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                    out.add(socket.inet_ntop(socket.AF_INET6, words))
    return out


def _grpc_port(web_port: int) -> int:
    cmd = next(c for c in _processes().values()
               if "--serve-web" in c and f"--web-viewer-port {web_port}" in c).split()
    return int(cmd[cmd.index("--port") + 1])


@pytest.mark.parametrize("listen, expect", [(None, {"127.0.0.1"}), ("0.0.0.0", {"0.0.0.0"})])
def test_the_web_viewer_listens_on_loopback_unless_told(tmp_path, listen, expect) -> None:
    """``pricemaker view --rerun serve-web`` (and ``run``, through the same function): the
    web page and the gRPC server listen on 127.0.0.1 only, as the router does;
    ``--web-listen 0.0.0.0`` opens both to other hosts."""
    cfg = write_config(tmp_path, end="2018-06-03T00:00:00")
    web = free_tcp_port()
    view = start("view", tmp_path, "view", "--config", str(cfg), "--rerun", "serve-web",
                 str(web), "--listen", f"tcp/127.0.0.1:{free_tcp_port()}",
                 *(("--web-listen", listen) if listen else ()))
    try:
        wait_for(lambda: serves_http(web), 60, "the web viewer")
        assert _listen_addresses(web) == expect
        assert _listen_addresses(_grpc_port(web)) == expect
        assert f"listening on {listen or '127.0.0.1'}" in view.output()
    finally:
        view.stop()
    wait_for(lambda: not _viewers(web), 20, "the viewer to stop with the view")
