"""Soak and fault benchmark: the MPC loop over Zenoh with and without a hostile flood
beside it, alternated (run: ``make soak``; prints figures, not part of the test run).

Each run is the paper's scenario (or ``--days`` of it) as an emulator and a bidder
process in lockstep; the flooded runs add ``benchmarks/flood.py``, a third process that
answers the market's latest state with garbage, oversized payloads and valid-looking but
hostile bids as fast as Zenoh takes them, for the whole run. Printed per run: intervals
per second, state-to-bid p99, what the market received, rejected and shed, and whether
``intervals.csv`` equals the clean run's. Targets: under the flood the loop keeps
>= 50 % of its clean rate, ``violations_after_shield`` stays 0, ``intervals.csv`` equals
the clean run's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timedelta
from pathlib import Path

import msgspec
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from foundation.config import load_config  # noqa: E402
from gateway.session import free_tcp_port  # noqa: E402

ENV = dict(os.environ, PYTHONPATH=str(REPO))


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "pricemaker.cli", *args]


ZENOH = REPO / "configs" / "zenoh"


def _creds() -> dict[str, str]:
    return dict(line.split(":", 1) for line in (ZENOH / "credentials.txt").read_text().split())


def one_run(config: Path, out: Path, flood: str, router: str | None = None) -> dict:
    """One loop; ``router``: the endpoint of the access-control router, every process
    its client as its own user (the flooder as the viewer)."""
    ep = router or f"tcp/127.0.0.1:{free_tcp_port()}"

    def join(user: str) -> list[str]:
        if router is None:
            return []
        path = out.with_name(f"{out.name}-{user}.password")
        path.write_text(_creds()[user] + "\n")
        return ["--mode", "client", "--connect", router, "--user", user,
                "--password-file", str(path)]

    emu = subprocess.Popen(_cli("emulator", "--config", str(config), "--out", str(out),
                                "--no-figures", "--overwrite",
                                *(join("emulator") if router else ["--listen", ep])),
                           cwd=REPO, env=ENV, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    flooder = None
    count = out.with_suffix(".flood")
    if flood:
        who = ["viewer", _creds()["viewer"]] if router else []
        flooder = subprocess.Popen([sys.executable, str(REPO / "benchmarks" / "flood.py"), ep,
                                    "3600", str(count), flood, *who], cwd=REPO, env=ENV)
        time.sleep(2.0)  # flooding before the loop starts
    bidder = subprocess.Popen(_cli("bidder", "--config", str(config), "--exit-on-finish",
                                   *(join("bidder-battery") if router else ["--connect", ep])),
                              cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
    emu.wait(3600)
    said, _ = bidder.communicate(timeout=120)
    sent = None
    if flooder is not None:
        flooder.terminate()
        flooder.wait(60)
        sent = int(count.read_text()) if count.exists() else None
    s = json.loads((out / "summary.json").read_text())
    svc = s["service"]
    bad = said.split("bad input ", 1)[-1].split("}", 1)[0] + "}" if "bad input" in said else "?"
    return {"rate": svc["intervals_per_s"], "p99": svc["state_to_bid_ms"].get("p99"),
            "bidder_bad_input": bad,
            "seconds": s["intervals"] / svc["intervals_per_s"],
            "received": svc["bids_received"], "rejected": svc["bids_rejected_total"],
            "shed": sum(svc["samples_shed"].values()), "sent": sent,
            "violations": s["violations_after_shield"],
            "without_bid": svc["intervals_without_bid"],
            "csv": (out / "intervals.csv").read_bytes()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "paper.yaml")
    ap.add_argument("--days", type=float, default=None, help="only the first N days")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--router", action=argparse.BooleanOptionalAction, default=True,
                    help="also the hostile cases through the access-control router")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        config = args.config
        if args.days:
            cfg = load_config(config)
            raw = msgspec.to_builtins(cfg, builtin_types=(datetime,))
            raw["data"]["end"] = cfg.data.start + timedelta(days=args.days)
            config = Path(d) / "soak.yaml"
            config.write_bytes(msgspec.yaml.encode(raw))
        kinds = ("", "mixed", "small")  # clean, then the two floods
        rows: dict[str, list[dict]] = {k: [] for k in kinds}
        clean_csv = None
        print("soak: the MPC loop over Zenoh, clean and under a hostile flood (mixed: with "
              "32 KB and 1 MB payloads; small: small messages only), alternated")
        for i in range(args.repeats):
            for flood in kinds:
                r = one_run(config, Path(d) / f"run-{i}-{flood or 'clean'}", flood)
                if not flood and clean_csv is None:
                    clean_csv = r["csv"]
                same = r["csv"] == clean_csv
                rows[flood].append(r)
                rate = (f"{r['sent'] / r['seconds']:,.0f}/s" if r["sent"] else "-")
                print(f"  {flood or 'clean'} {i + 1}: {r['rate']:7.1f} intervals/s, state-to-bid "
                      f"p99 {r['p99']:.2f} ms; flood sent {r['sent'] or '-'} ({rate}), market "
                      f"received {r['received']}, rejected {r['rejected']}, shed {r['shed']}; "
                      f"violations after shield {r['violations']}, intervals without bid "
                      f"{r['without_bid']}; intervals.csv {'= clean' if same else 'DIFFERS'}")
        clean = float(np.median([r["rate"] for r in rows[""]]))
        for flood in kinds[1:]:
            rate = float(np.median([r["rate"] for r in rows[flood]]))
            print(f"  median, {flood} flood: {rate:.1f} intervals/s = {rate / clean:.0%} of the "
                  f"clean {clean:.1f} (target >= 50 %); intervals.csv = clean in every run: "
                  f"{all(r['csv'] == clean_csv for r in rows[flood])}; violations after "
                  f"shield: {max(r['violations'] for r in rows[flood])} (target 0)")
        if args.router:
            _through_router(config, Path(d), args.repeats, clean_csv)


def _through_router(config: Path, d: Path, repeats: int, clean_csv: bytes | None) -> None:
    """The hostile cases through the access-control router: the flooder, an
    authenticated viewer, also forges the market's own messages to the bidder (a state
    ahead within the span, its telemetry, "finished"), which nothing in the messages can
    tell from the real ones; the router drops every publication off its role's keys."""
    import contextlib

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen(_cli("router", "--listen", ep, "--zenoh-config",
                                   str(ZENOH / "router-acl.json5"), "--credentials",
                                   str(ZENOH / "credentials.txt")),
                              cwd=REPO, env=ENV, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        time.sleep(3.0)
        print("soak through the access-control router (every process its client as its own "
              "user; the flood as the viewer, with forged market messages), alternated")
        rates: dict[str, list[float]] = {"": [], "market": []}
        for i in range(repeats):
            for flood in ("", "market"):
                r = one_run(config, d / f"router-{i}-{flood or 'clean'}", flood, router=ep)
                rates[flood].append(r["rate"])
                print(f"  {flood or 'clean'} {i + 1}: {r['rate']:7.1f} intervals/s; flood sent "
                      f"{r['sent'] or '-'}, market received {r['received']}, rejected "
                      f"{r['rejected']}; bidder's bad input {r['bidder_bad_input']}; "
                      f"intervals.csv {'= clean' if r['csv'] == clean_csv else 'DIFFERS'}")
        ratio = float(np.median(rates["market"])) / float(np.median(rates[""]))
        print(f"  median through the router: flooded {ratio:.0%} of its clean rate")
    finally:
        router.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            router.wait(30)

if __name__ == "__main__":
    main()
