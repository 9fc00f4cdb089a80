"""``pricemaker run`` owns its services: whatever stops it, they stop too; the router is
safe by default; a bidder with no market says so and gives up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import REPO
from tests.services.helpers import start, wait_for, write_config


def _children_of(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["term", "kill"])
def test_stopping_run_stops_every_service(tmp_path, sig) -> None:
    """SIGTERM or SIGKILL of `pricemaker run` itself (not Ctrl-C to its group): no emulator,
    bidder or trainer outlives it, and none goes on to write a complete-looking run."""
    cfg = write_config(tmp_path, end="2018-10-01T00:00:00")
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "supervised_ac",
                "--out", str(tmp_path / "o"), "--no-figures", "--no-view", "--no-report")
    wait_for(lambda: "bidder battery is alive" in run.output(), 90, "the loop running")
    kids = wait_for(lambda: (k := _children_of(run.popen.pid)) and len(k) == 3 and k, 30,
                    "emulator, bidder and trainer")
    os.kill(run.popen.pid, sig)
    rc = run.popen.wait(30)
    assert rc == (143 if sig == signal.SIGTERM else -9)
    if sig == signal.SIGTERM:
        assert "terminated; services stopped" in run.output()
    wait_for(lambda: not any(_alive(k) for k in kids), 30, "every service to stop")
    summary = (tmp_path / "o" / "supervised_ac" / "summary.json")
    if summary.exists():
        import json

        assert json.loads(summary.read_text())["complete"] is False


def test_the_router_listens_on_loopback_and_warns_of_demo_credentials(tmp_path) -> None:
    """With the shipped access-control config and no --listen, the router binds loopback
    only and says so; the demo credentials get a loud warning."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, "-m", "pricemaker.cli", "router", "--zenoh-config",
                          "configs/zenoh/router-acl.json5", "--credentials",
                          "configs/zenoh/credentials.txt"], cwd=REPO, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert line.strip() == "router listening on tcp/127.0.0.1:7447 (loopback only)"
        # Every socket listening on port 7447 (0x1D17), from the kernel's own table: only
        # 127.0.0.1 (0100007F), none on all interfaces.
        bound = [line.split()[1].split(":")[0] for line in open("/proc/net/tcp").read()
                 .splitlines()[1:] if line.split()[1].endswith(":1D17")
                 and line.split()[3] == "0A"]
        assert bound == ["0100007F"], bound
        assert not [line for line in open("/proc/net/tcp6").read().splitlines()[1:]
                    if line.split()[1].endswith(":1D17") and line.split()[3] == "0A"]
    finally:
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=10)
    assert "WARNING" in err and "DEMO credentials" in err


def test_a_bidder_with_no_market_says_so_and_gives_up(tmp_path) -> None:
    """An --exit-on-finish bidder started where no market runs (or after it ended) does
    not wait forever in silence: it warns, and exits 1 with the reason."""
    cfg = write_config(tmp_path, end="2018-06-02T02:00:00")
    t0 = time.monotonic()
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect",
                   "tcp/127.0.0.1:9", "--exit-on-finish", "--no-market-s", "2")
    assert bidder.wait(60) == 1
    assert time.monotonic() - t0 < 60
    out = bidder.output()
    assert "no market heard after 2 s" in out and "error: no market heard in 2 s" in out


def test_cli_mistakes_are_one_line_errors(tmp_path) -> None:
    """Each of these gave a traceback: now a one-line reason and exit 2."""
    cfg = write_config(tmp_path, end="2018-06-02T02:00:00")
    cases = [
        (["run", "--config", str(cfg), "--out", str(tmp_path / "r"), "--seeds", "0"],
         "--seeds: '0' must be a whole number of at least 1"),
        (["bidder", "--config", str(cfg), "--user", "bidder-battery"],
         "needs a password"),
        (["sweep", "--config", str(cfg), "--out", str(tmp_path / "s"), "--power-mw", "-5"],
         "--power-mw: '-5' must be a positive number"),
        (["heldout", "--config", str(cfg), "--out", str(tmp_path / "h"), "--split",
          "2019-01-01T00:00:00"], "must fall inside the scenario's span"),
        (["simulate", "--config", str(cfg), "--controller", "mpc", "--out",
          str(tmp_path / "x"), "--seed", "-1"], "--seed: '-1' must be a whole number"),
        (["bidder", "--config", str(cfg), "--controller", "nonsense"],
         "invalid choice: 'nonsense'"),
    ]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    for argv, says in cases:
        r = subprocess.run([sys.executable, "-m", "pricemaker.cli", *argv], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and says in r.stderr, (argv, r.stderr)
        assert "Traceback" not in r.stderr, (argv, r.stderr)


def test_run_refuses_an_earlier_run_and_overwrite_leaves_nothing_of_it(tmp_path) -> None:
    """Re-running into an --out kept the old figures/ and an old controller's directory
    beside the new comparison: now it is refused, and --overwrite removes all of it."""
    cfg = write_config(tmp_path, end="2018-06-02T02:00:00",
                       clock={"gate_timeout_s": 0.5})
    out = tmp_path / "o"
    for stale in ("mpc/intervals.csv", "figures/cumulative_revenue.png", "comparison.json",
                  "oracle_gap.csv"):
        (out / stale).parent.mkdir(parents=True, exist_ok=True)
        (out / stale).write_text("from an earlier run")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    argv = [sys.executable, "-m", "pricemaker.cli", "run", "--config", str(cfg),
            "--controllers", "mpc_dp_known", "--out", str(out), "--no-view", "--no-figures"]
    r = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "holds an earlier run" in r.stderr and "--overwrite" in r.stderr
    r = subprocess.run([*argv, "--overwrite"], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert not (out / "mpc").exists()  # the earlier run's controller is gone
    assert (out / "mpc_dp_known" / "intervals.csv").exists()
    for path in out.rglob("*"):  # and nothing it wrote is left anywhere
        assert not path.is_file() or b"from an earlier run" not in path.read_bytes(), path
    # Everything a run writes is known to --overwrite (oracle.csv and oracle_gap.csv were
    # not, and a --no-report run would have kept an earlier run's beside its own).
    from pricemaker.experiment import run_outputs

    assert run_outputs(out) == sorted(p.name for p in out.iterdir())
