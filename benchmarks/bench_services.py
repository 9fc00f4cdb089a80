"""Benchmark of the distributed loop: prints figures beside targets, asserts nothing
(run: ``make bench``).

1. Zenoh loopback round trip between two processes (for scale).
2. The paper's MPC run as two processes in lockstep (``pricemaker run``), with the
   paper's solver (proxsuite, the default) and with PIQP (``mpc.solver: piqp``), each
   without the live view and with it (saving a recording), all alternated in one run:
   intervals per second, the state-to-bid latency across processes (p50, p99, measured by
   the emulator from publishing MarketState to receiving the Bid) and the view's cost
   (five rounds; the cost is the median of the five back-to-back pairs), and the floor
   no lockstep loop can beat: the bidder's decision timed in one process, plus a round
   trip, plus the market's time from a bid to the next state.
3. The full paper span checked against ``pricemaker simulate``: intervals.csv identical.
4. The paper's span with the learned bidder (emulator, bidder and trainer, strict mode):
   intervals per second, the same intervals.csv as the in-process run, trainer updates,
   each process's peak resident memory.
5. Where each loop's time goes: a py-spy profile of each run above, its top entries.
6. Zenoh's threads: the services' defaults (the bidder and the trainer on two threads,
   one of them sending; the market on Zenoh's own pools; ``ZenohConfig.runtime``)
   against Zenoh's pools in every process, the MPC loop and the learner loop alternated
   (three pairs each).

Targets (issue 16, on the 2-core machine): the MPC loop >= 1,000 intervals/s with state
to bid p99 <= 2 ms; the learner's three processes >= 300 intervals/s (the paper span in
<= 20 s) and bit for bit the in-process run; the view <= 3 % of the loop's rate; peak
memory bidder <= 400 MB, trainer <= 500 MB.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.profiles import print_profile, profile  # noqa: E402
from gateway.session import (  # noqa: E402
    QOS,
    ZenohConfig,
    direct,
    free_tcp_port,  # noqa: E402
    open_session,
)


def bench_rtt(n: int) -> float:
    """Prints the round trip's p50 and p99; returns the p50 (ms)."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    with open_session(ZenohConfig(listen=(ep,))) as s:
        pongs: queue.Queue = queue.Queue()
        alive: queue.Queue = queue.Queue()
        s.declare_subscriber("bench/pong", direct(lambda smp: pongs.put(time.perf_counter())))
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
    return float(np.median(r))


def decision_ms(config: Path, intervals: int = 2000) -> float:
    """The MPC bidder's decision (plan and shield, ``BidderCore.act``) in one process, in
    the paper run's closed loop: median ms over its first ``intervals``."""
    from bidder.agent import BidderCore
    from bidder.shield import Shield
    from foundation.config import load_config
    from market_emulator.env import MarketEnv
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for

    cfg = load_config(config)
    scenario = build_scenario(cfg)
    env = MarketEnv(scenario, market_id="m", agent_id=cfg.services.agent_id)
    env.reset(seed=cfg.seed)
    core = BidderCore(controller_for("mpc", scenario), Shield(cfg.battery, scenario.energy_hours),
                      cfg.services.agent_id)
    times = []
    for _ in range(min(intervals, scenario.n_intervals)):
        state, telemetry = env.market_state(), env.telemetry()
        t0 = time.perf_counter()
        bid = core.act(state, telemetry)
        times.append(time.perf_counter() - t0)
        env.step_bid(None if bid.abstain else bid)
    return float(np.median(times)) * 1e3


def piqp_config(config: Path, out: Path) -> Path:
    """``config`` with ``mpc.solver: piqp`` (the banded interior point)."""
    text = config.read_text()
    if "\nmpc:\n" not in text:
        raise SystemExit(f"{config} has no mpc section to set the solver in")
    path = out / f"{config.stem}-piqp.yaml"
    path.write_text(text.replace("\nmpc:\n", "\nmpc:\n  solver: piqp\n", 1))
    return path


def _run(config: Path, controller: str, out: Path, *extra: str,
         env: dict[str, str] | None = None) -> tuple[dict, str, float]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pricemaker.cli", "run", "--config", str(config),
                        "--controllers", controller, "--out", str(out), "--no-figures",
                        "--no-report", *extra], cwd=REPO, check=True, capture_output=True,
                       text=True, env=env)
    total = time.perf_counter() - t0
    return json.loads((out / controller / "summary.json").read_text()), p.stdout, total


def bench_loop(config: Path, repeats: int) -> None:
    """The MPC run, both solvers, without and with the live view, all alternated."""
    print("2. paper MPC run as two processes, lockstep (target >= 1,000 intervals/s, state "
          "to bid p99 <= 2 ms; the view <= 3 %)")
    with tempfile.TemporaryDirectory() as tmp:
        configs = {"proxsuite (default)": config, "piqp": piqp_config(config, Path(tmp))}
        figures: dict[tuple[str, bool], list[tuple[float, float, float]]] = {}
        view_cpu: dict[str, list[float]] = {}
        for i in range(repeats):
            for solver, cfg in configs.items():
                # Which goes first alternates: the machine's speed drifts within minutes.
                for view in ((False, True) if i % 2 == 0 else (True, False)):
                    out = Path(tmp) / f"run-{i}-{view}"
                    extra = ["--rerun", "save", str(out / "live.rrd")] if view else ["--no-view"]
                    s, stdout, total = _run(cfg, "mpc", out, *extra)
                    svc = s["service"]
                    lat = svc["state_to_bid_ms"]
                    figures.setdefault((solver, view), []).append(
                        (svc["intervals_per_s"], lat["p50"], lat["p99"],
                         svc["gate_to_next_state_ms"]["p50"]))
                    line = (f"   {solver:19s} {'with' if view else 'without':7s} view, run "
                            f"{i + 1}: {svc['intervals_per_s']:6.1f} intervals/s, state to bid "
                            f"p50 {lat['p50']:.3f} ms p99 {lat['p99']:.3f} ms; wall {total:.1f} s")
                    if view:
                        m = re.search(r"^view: (.*)$", stdout, re.M)
                        said = m.group(1) if m else "?"
                        size = (out / "live.rrd").stat().st_size / 1e6
                        line += f"\n      view: {said}; recording {size:.1f} MB"
                        cpu = re.search(r"CPU ([\d.]+) s after ready", said)
                        if cpu:
                            # Its CPU against the loop's own time: the share of a core the
                            # view took while the loop ran (freer of the machine's drift
                            # than the rate's difference between two runs).
                            loop_s = s["intervals"] / svc["intervals_per_s"]
                            view_cpu.setdefault(solver, []).append(float(cpu.group(1)) / loop_s)
                    print(line)
                    subprocess.run(["rm", "-rf", str(out)], check=False)
        rtt = bench_rtt(300)
        for solver in configs:
            rates = {}
            for view in (False, True):
                a = np.asarray(figures[(solver, view)])
                rates[view] = float(np.median(a[:, 0]))
                p99 = float(np.median(a[:, 2]))
                print(f"   {solver:19s} {'with' if view else 'without':7s} view, median of "
                      f"{repeats}: {rates[view]:6.1f} intervals/s (target >= 1,000: "
                      f"{'met' if rates[view] >= 1000 else 'NOT MET'}), p99 state to bid "
                      f"{p99:.3f} ms (target <= 2 ms: {'met' if p99 <= 2 else 'NOT MET'})")
            # What no lockstep loop can beat: each interval the bidder decides, its bid
            # and the next state cross the wire (one round trip) and the market clears.
            act = decision_ms(configs[solver])
            gate = float(np.median(np.asarray(figures[(solver, False)])[:, 3]))
            floor = act + rtt + gate
            print(f"   {solver:19s} floor of a lockstep interval: the decision in one process "
                  f"{act:.3f} ms + a round trip {rtt:.3f} ms + the market's bid to next state "
                  f"{gate:.3f} ms = {floor:.3f} ms, at most {1000.0 / floor:,.0f} intervals/s "
                  f"(the loop reaches {100.0 * rates[False] * floor / 1000.0:.0f} % of it)")
            # Each pair ran back to back: its ratio is freer of the machine's drift than
            # the ratio of the medians; both are printed, and the spread of the pairs.
            pairs = [100.0 * (1.0 - w[0] / wo[0])
                     for wo, w in zip(figures[(solver, False)], figures[(solver, True)],
                                      strict=True)]
            cost = float(np.median(pairs))
            print(f"   {solver:19s} the view costs the loop {cost:.1f} % (median of {repeats} "
                  f"back-to-back pairs: {', '.join(f'{c:+.1f}' for c in pairs)} %; of the "
                  f"medians {100.0 * (1.0 - rates[True] / rates[False]):.1f} %) (target <= 3 %: "
                  f"{'met' if cost <= 3 else 'NOT MET'})")
            if view_cpu.get(solver):
                shares = view_cpu[solver]
                print(f"   {solver:19s} the view's CPU from its ready signal to its exit, per "
                      f"second of the loop: {100.0 * float(np.median(shares)):.1f} % of a core "
                      f"(runs {', '.join(f'{100.0 * c:.1f}' for c in shares)} %)")


def _same_as_simulate(config: Path, controller: str, out: Path) -> bool:
    """Whether ``out/run``'s ``intervals.csv`` of ``controller`` equals, byte for byte, the
    in-process run's (written to ``out/sim``)."""
    subprocess.run([sys.executable, "-m", "pricemaker.cli", "simulate", "--config",
                    str(config), "--controller", controller, "--out", str(out / "sim"),
                    "--no-figures", "--no-progress"], cwd=REPO, check=True,
                   stdout=subprocess.DEVNULL)
    return (out / "run" / controller / "intervals.csv").read_bytes() == \
        (out / "sim" / "intervals.csv").read_bytes()


def bench_same(config: Path) -> None:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        s, _, _ = _run(config, "mpc", out / "run", "--no-view")
        same = _same_as_simulate(config, "mpc", out)
        print(f"3. intervals.csv of the distributed MPC run equals the in-process run's: "
              f"{'yes, bit for bit' if same else 'NO'} ({s['intervals']} rows)")


def bench_learning(config: Path) -> None:
    """The paper's span with the learned bidder: emulator, bidder and trainer, strict."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        s, text, total = _run(config, "supervised_ac", out / "run", "--no-view")
        same = _same_as_simulate(config, "supervised_ac", out)
        svc = s["service"]
        rss, own = {}, {}
        for m in re.finditer(r"^(\w+): .*?peak RSS (\d+) MB(?: \((\d+) MB of it its own\))?",
                             text, re.M):
            rss[m.group(1)] = float(m.group(2))
            if m.group(3):
                own[m.group(1)] = float(m.group(3))
        ups = re.search(r"(\d+) updates/s of learning", text)
        upd = re.search(r"update p50 ([\d.]+) ms", text)
        rate = svc["intervals_per_s"]
        loop_s = s["intervals"] / rate if rate else float("nan")
        print(f"4. paper span, learned bidder (supervised_ac), three processes, strict "
              f"({s['intervals']} intervals)")
        print(f"   loop      : {rate:.1f} intervals/s, {loop_s:.1f} s (target >= 300 /s, "
              f"<= 20 s: {'met' if rate >= 300 else 'NOT MET'}); {total:.1f} s with start-up; "
              f"state to bid p50 {svc['state_to_bid_ms']['p50']:.2f} ms")
        print(f"   intervals.csv equals the in-process run's: {'yes, bit for bit' if same else 'NO'}")
        print(f"   trainer   : {ups.group(1) if ups else '?'} updates/s while learning "
              f"(update p50 {upd.group(1) if upd else '?'} ms in the service)")
        b, t = rss.get("bidder", float("nan")), rss.get("trainer", float("nan"))
        print(f"   peak RSS  : bidder {b:.0f} MB (target <= 400: {'met' if b <= 400 else 'NOT MET'}), "
              f"trainer {t:.0f} MB (target <= 500: {'met' if t <= 500 else 'NOT MET'}), "
              f"emulator {rss.get('emulator', float('nan')):.0f} MB")
        print(f"   own memory: bidder {own.get('bidder', float('nan')):.0f} MB, trainer "
              f"{own.get('trainer', float('nan')):.0f} MB, emulator "
              f"{own.get('emulator', float('nan')):.0f} MB (anonymous, at exit: the rest of "
              f"the peak RSS is shared library pages)")


def bench_runtime(config: Path, repeats: int) -> None:
    """Zenoh's threads: the services' defaults (``ZenohConfig.runtime``: two threads in the
    bidder and the trainer) against Zenoh's own pools in every process (``ZENOH_RUNTIME=()``),
    alternated."""
    print("6. Zenoh's threads: the services' defaults (bidder and trainer on two threads) "
          f"against Zenoh's pools in every process, alternated, {repeats} pairs each")
    own = dict(os.environ, ZENOH_RUNTIME="()")
    two = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    with tempfile.TemporaryDirectory() as d:
        for controller in ("mpc", "supervised_ac"):
            two_rates: list[float] = []
            own_rates: list[float] = []
            for i in range(repeats):
                order = ((two, two_rates), (own, own_rates))
                for j, (env, rates) in enumerate(order if i % 2 == 0 else order[::-1]):
                    s, _, _ = _run(config, controller, Path(d) / f"{controller}-{i}-{j}",
                                   "--no-view", env=env)
                    rates.append(s["service"]["intervals_per_s"])
            gains = [100.0 * (a / b - 1.0) for a, b in zip(two_rates, own_rates, strict=True)]
            print(f"   {controller:14s} defaults {', '.join(f'{r:.0f}' for r in two_rates)} /s;"
                  f" Zenoh's pools {', '.join(f'{r:.0f}' for r in own_rates)} /s; the defaults "
                  f"faster by {', '.join(f'{g:+.1f}' for g in gains)} % (median "
                  f"{float(np.median(gains)):+.1f} %)")


def bench_profiles(config: Path) -> None:
    print("5. where the time goes")
    base = [sys.executable, "-m", "pricemaker.cli", "run", "--config", str(config),
            "--no-figures", "--no-report"]
    with tempfile.TemporaryDirectory() as d:
        print_profile("MPC loop, proxsuite", profile(
            [*base, "--controllers", "mpc", "--out", f"{d}/a", "--no-view"], REPO))
        print_profile("MPC loop with the view", profile(
            [*base, "--controllers", "mpc", "--out", f"{d}/b", "--rerun", "save",
             f"{d}/live.rrd"], REPO))
        print_profile("learner loop, strict", profile(
            [*base, "--controllers", "supervised_ac", "--out", f"{d}/c", "--no-view"], REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer pings")
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "paper.yaml")
    ap.add_argument("--only", nargs="+", choices=list(SECTIONS), default=list(SECTIONS),
                    help="run only these sections")
    args = ap.parse_args()
    for name in args.only:
        SECTIONS[name](args)


SECTIONS: dict[str, Callable[[argparse.Namespace], None]] = {
    "rtt": lambda a: bench_rtt(500 if a.quick else 5000),
    "loop": lambda a: bench_loop(a.config, 2 if a.quick else 5),
    "same": lambda a: bench_same(a.config),
    "learning": lambda a: bench_learning(a.config),
    "profiles": lambda a: bench_profiles(a.config),
    "runtime": lambda a: bench_runtime(a.config, 2 if a.quick else 3),
}


if __name__ == "__main__":
    main()
