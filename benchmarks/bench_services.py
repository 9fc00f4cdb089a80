"""Benchmark of the distributed loop: prints figures, asserts nothing (run: ``make bench``).

1. Zenoh loopback round trip between two processes (for scale).
2. The paper's MPC run as two processes in lockstep (``pricemaker run``): intervals per
   second, and the state-to-bid latency across processes (p50, p99), measured by the
   emulator from publishing MarketState to receiving the Bid; without the live view and
   with it (saving a recording), alternated, so the view's cost is seen.
3. The full paper span checked against ``pricemaker simulate``: intervals.csv identical.

4. The paper's span with the learned bidder (emulator, bidder and trainer, strict mode):
   wall time, trainer updates per second, and each process's peak resident memory.

Targets on the 2-core machine: >= 500 intervals per second; p99 state-to-bid <= 5 ms at
horizon 48; the learned run <= 120 s; bidder <= 500 MB and trainer <= 1 GB resident.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gateway.session import (  # noqa: E402
    QOS,
    ZenohConfig,
    free_tcp_port,  # noqa: E402
    open_session,
)


def bench_rtt(n: int) -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    with open_session(ZenohConfig(listen=(ep,))) as s:
        pongs: queue.Queue = queue.Queue()
        alive: queue.Queue = queue.Queue()
        s.declare_subscriber("bench/pong", lambda smp: pongs.put(time.perf_counter()))
        s.liveliness().declare_subscriber("bench/alive/*", lambda smp: alive.put(1), history=True)
        echo = subprocess.Popen([sys.executable, str(REPO / "benchmarks" / "zenoh_echo.py"), ep],
                                cwd=REPO, env=env)
        alive.get(timeout=60)
        pub = s.declare_publisher("bench/ping", **QOS["market"].publisher_kwargs())
        payload = b"x" * 1024  # about a MarketState with a 48-step forecast
        rtts = []
        for i in range(n + 100):
            t0 = time.perf_counter()
            pub.put(payload)
            t1 = pongs.get(timeout=10)
            if i >= 100:
                rtts.append(t1 - t0)
        pub.put(b"stop")
        echo.wait(30)
    r = np.array(rtts) * 1e3
    print(f"1. Zenoh loopback round trip (1 KiB, two processes, {n} pings): "
          f"p50 {np.median(r):.3f} ms, p99 {np.percentile(r, 99):.3f} ms")


def bench_loop(config: Path, repeats: int) -> None:
    """The MPC run without and with the live view (saving a recording), alternated."""
    import re

    print("2. paper MPC run as two processes, lockstep: without / with the live view")
    figures: dict[bool, list[tuple[float, float, float]]] = {False: [], True: []}
    for i in range(repeats):
        for view in (False, True):
            with tempfile.TemporaryDirectory() as d:
                out = Path(d)
                t0 = time.perf_counter()
                p = subprocess.run([
                    sys.executable, "-m", "pricemaker.cli", "run", "--config", str(config),
                    "--controllers", "mpc", "--out", str(out / "run"), "--no-figures",
                    "--no-report", *(["--rerun", "save", str(out / "live.rrd")] if view
                                     else ["--no-view"])],
                    cwd=REPO, check=True, capture_output=True, text=True)
                total = time.perf_counter() - t0
                s = json.loads((out / "run" / "mpc" / "summary.json").read_text())
                svc = s["service"]
                lat = svc["state_to_bid_ms"]
                figures[view].append((svc["intervals_per_s"], lat["p50"], lat["p99"]))
                line = (f"   {'with' if view else 'without':7s} view, run {i + 1}: "
                        f"{svc['intervals_per_s']:6.1f} intervals/s, state-to-bid p50 "
                        f"{lat['p50']:.3f} ms p99 {lat['p99']:.3f} ms; wall {total:.1f} s")
                if view:
                    m = re.search(r"^view: (.*)$", p.stdout, re.M)
                    size = (out / "live.rrd").stat().st_size / 1e6
                    line += f"\n      view: {m.group(1) if m else '?'}; recording {size:.1f} MB"
                print(line)
    for view in (False, True):
        a = np.asarray(figures[view])
        print(f"   {'with' if view else 'without':7s} view, median of {repeats}: "
              f"{np.median(a[:, 0]):6.1f} intervals/s (target >= 500), p99 state-to-bid "
              f"{np.median(a[:, 2]):.3f} ms (target <= 5 ms)")

def bench_same(config: Path) -> None:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        subprocess.run([sys.executable, "-m", "pricemaker.cli", "run", "--config", str(config),
                        "--controllers", "mpc", "--out", str(out / "run"), "--no-figures",
                        "--no-report"], cwd=REPO, check=True, stdout=subprocess.DEVNULL)
        s = json.loads((out / "run" / "mpc" / "summary.json").read_text())
        subprocess.run([sys.executable, "-m", "pricemaker.cli", "simulate", "--config",
                        str(config), "--controller", "mpc", "--out", str(out / "sim"),
                        "--no-figures", "--no-progress"], cwd=REPO, check=True,
                       stdout=subprocess.DEVNULL)
        same = (out / "run" / "mpc" / "intervals.csv").read_bytes() == \
            (out / "sim" / "intervals.csv").read_bytes()
        print(f"3. intervals.csv of the distributed run (with its view) equals the "
              f"in-process run's: "
              f"{'yes, bit for bit' if same else 'NO'} ({s['intervals']} rows)")


def bench_learning(config: Path) -> None:
    """The paper's span with the learned bidder: emulator, bidder and trainer, strict."""
    import re

    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "pricemaker.cli", "run", "--config", str(config),
                            "--controllers", "supervised_ac", "--out", str(out / "run"),
                            "--no-figures", "--no-report"], cwd=REPO, check=True,
                           capture_output=True, text=True)
        total = time.perf_counter() - t0
        s = json.loads((out / "run" / "supervised_ac" / "summary.json").read_text())
        text = p.stdout
        rss = {m.group(1): float(m.group(2)) for m in re.finditer(
            r"^(\w+): .*?peak RSS (\d+) MB", text, re.M)}
        ups = re.search(r"(\d+) updates/s of learning", text)
        upd = re.search(r"update p50 ([\d.]+) ms", text)
        print(f"4. paper span, learned bidder, three processes, strict ({s['intervals']} intervals)")
        print(f"   wall time : {total:.1f} s (loop {s['wall_time_s']:.1f} s)   (target <= 120 s)")
        print(f"   trainer   : {ups.group(1) if ups else '?'} updates/s while learning "
              f"(update p50 {upd.group(1) if upd else '?'} ms)")
        print(f"   peak RSS  : bidder {rss.get('bidder', float('nan')):.0f} MB (target <= 500), "
              f"trainer {rss.get('trainer', float('nan')):.0f} MB (target <= 1,000), "
              f"emulator {rss.get('emulator', float('nan')):.0f} MB, "
              f"view {rss.get('view', float('nan')):.0f} MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer pings")
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "paper.yaml")
    args = ap.parse_args()
    bench_rtt(500 if args.quick else 5000)
    bench_loop(args.config, 2 if args.quick else 3)
    bench_same(args.config)
    bench_learning(args.config)


if __name__ == "__main__":
    main()
