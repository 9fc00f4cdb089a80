"""Scale: N batteries, each on its own market, streaming to one trainer (prints figures,
asserts nothing; run: ``make scale`` or ``python benchmarks/bench_scale.py``).

For each N: one trainer (``--agents b1,..,bN``, one shared policy), N emulators
(markets m1..mN, lockstep) and N learned bidders (``supervised_ac``, async: each acts on
the newest weights it has, so no bidder waits for another's learning), every process
spawned afresh on loopback. Printed per N: each market's loop rate (intervals per second,
from its summary.json), the rate of all markets together, the trainer's updates per
second while it learned, its update p50, and how long after the last market ended the
trainer had learned every transition (its lag: the trainer falling behind; each bidder
exits once all its transitions are acknowledged). Where the total rate stops rising, the
machine is saturated: on 2 cores, every process beyond two shares them.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import msgspec

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from foundation.config import load_config  # noqa: E402
from gateway.session import free_tcp_port  # noqa: E402


def _start(log: Path, *args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    with log.open("ab") as f:
        return subprocess.Popen([sys.executable, "-m", "pricemaker.cli", *args], cwd=REPO,
                                env=env, stdout=f, stderr=subprocess.STDOUT)


def run_once(n: int, end: datetime, work: Path) -> dict:
    base = msgspec.to_builtins(load_config(REPO / "configs" / "paper.yaml"),
                               builtin_types=(datetime,))
    base["data"]["end"] = end
    configs = []
    for i in range(1, n + 1):
        raw = copy.deepcopy(base)
        raw["data"]["end"] = end
        raw["services"]["market_id"], raw["services"]["agent_id"] = f"m{i}", f"b{i}"
        raw["services"]["clock"]["start_timeout_s"] = 300.0
        path = work / f"m{i}.yaml"
        path.write_bytes(msgspec.yaml.encode(raw))
        load_config(path)
        configs.append(path)
    trainer_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    agents = ",".join(f"b{i}" for i in range(1, n + 1))
    t0 = time.perf_counter()
    trainer = _start(work / "trainer.log", "trainer", "--config", str(configs[0]), "--listen",
                     trainer_ep, "--agents", agents, "--policy", "shared")
    emus, bidders = [], []
    for i, path in enumerate(configs, 1):
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        emus.append(_start(work / f"emulator{i}.log", "emulator", "--config", str(path),
                           "--out", str(work / f"out{i}"), "--no-figures", "--listen", ep,
                           "--controller", "supervised_ac"))
        bidders.append(_start(work / f"bidder{i}.log", "bidder", "--config", str(path),
                              "--controller", "supervised_ac", "--learning", "async",
                              "--connect", ep, "--connect", trainer_ep, "--exit-on-finish"))
    for p in emus:
        p.wait(3600)
    markets_done = time.perf_counter() - t0
    for p in bidders:  # each exits once the trainer has acknowledged all its transitions
        p.wait(600)
    learned_all = time.perf_counter() - t0
    trainer.terminate()
    trainer.wait(60)
    rates, intervals = [], 0
    for i in range(1, n + 1):
        s = json.loads((work / f"out{i}" / "summary.json").read_text())
        rates.append(s["service"]["intervals_per_s"])
        intervals += s["intervals"]
    log = (work / "trainer.log").read_text(errors="replace")
    learned = re.search(r"(\d+) transitions learned", log)
    ups = re.search(r"update p50 ([\d.]+) ms.*?; (\d+) updates/s", log)
    unacknowledged = 0
    for i in range(1, n + 1):
        m = re.search(r"(\d+) transitions sent \((\d+) acknowledged",
                      (work / f"bidder{i}.log").read_text(errors="replace"))
        unacknowledged += int(m.group(1)) - int(m.group(2)) if m else 0
    return {"n": n, "rates": rates, "total_rate": sum(rates),
            "wall_s": markets_done, "intervals": intervals,
            "learned": int(learned.group(1)) if learned else None,
            "update_p50_ms": float(ups.group(1)) if ups else None,
            "updates_per_s": int(ups.group(2)) if ups else None,
            "trainer_lag_s": learned_all - markets_done, "unacknowledged": unacknowledged}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--days", type=int, default=7, help="span of each market (from 2 June)")
    args = ap.parse_args()
    end = datetime(2018, 6, 2 + args.days)
    print(f"Scale: N batteries on N markets, one trainer (shared policy), supervised_ac "
          f"async, {args.days} days each, {os.cpu_count()} cores")
    print("   N  market loop rate, intervals/s (each)          all markets  "
          "trainer updates/s  update p50  trainer lag at end")
    rows = []
    for n in args.n:
        with tempfile.TemporaryDirectory() as d:
            r = run_once(n, end, Path(d))
        rows.append(r)
        each = ", ".join(f"{x:.0f}" for x in r["rates"])
        never = f" ({r['unacknowledged']} never acknowledged)" if r["unacknowledged"] else ""
        print(f"  {n:2d}  {each:44s}  {r['total_rate']:8.0f}/s  {r['updates_per_s'] or 0:14d}"
              f"  {r['update_p50_ms'] or 0:7.2f} ms  {r['trainer_lag_s']:8.1f} s{never}",
              flush=True)
    best = max(rows, key=lambda r: r["total_rate"])
    print(f"   the markets together are fastest at N = {best['n']} "
          f"({best['total_rate']:.0f} intervals/s); beyond it they share the cores")


if __name__ == "__main__":
    main()
