"""The ``pricemaker`` command line.

    pricemaker data build --source DIR [--out FILE]
    pricemaker simulate --config FILE --controller mpc --out DIR [--accounting faithful]
    pricemaker run --config FILE --controllers mpc --out DIR      (emulator + bidder processes)
    pricemaker emulator --config FILE --out DIR [--listen EP] [--connect EP] [--mode M]
    pricemaker bidder --config FILE [--connect EP] [--mode M] [--exit-on-finish]
    pricemaker feed --config FILE --source URL|DIR --out DIR     (the real market, shadow)
    pricemaker view --config FILE [--rerun save FILE|spawn|connect URL|serve-web [PORT]]
    pricemaker router --listen EP [--zenoh-config FILE]
    pricemaker sweep --config FILE --out DIR [--regions ..] [--power-mw ..] [--duration-h ..]
    pricemaker heldout --config FILE --out DIR [--split 2018-08-01T00:00:00] [--seeds 3]
    pricemaker players --out DIR [--config FILE] [--fleet-config FILE]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main"]


def _data_build(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from market_emulator.dataset import build_dataset

    prov = build_dataset(args.source, args.out,
                         progress=lambda files: tqdm(files, desc="reports", unit="file"))
    print(f"wrote {prov['file']}: {prov['rows']} rows from {len(prov['source_files'])} reports "
          f"(sha256 {prov['file_sha256'][:16]}...)")
    for key, cov in prov["coverage"].items():
        print(f"  {key:12s} {cov['first_interval_end']} .. {cov['last_interval_end']} "
              f"({cov['intervals']} intervals)")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pricemaker.config import load_config
    from pricemaker.simulate import simulate

    overrides: dict[str, object] = {"accounting": args.accounting} if args.accounting else {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    config = load_config(args.config, **overrides)
    result = simulate(
        config, args.controller, args.out, figures=not args.no_figures,
        progress=None if args.no_progress else
        (lambda it: tqdm(it, desc=f"{config.name}/{args.controller}", unit="interval",
                         mininterval=0.5)),
    )
    s = result.summary
    keys = ("scenario", "controller", "accounting", "intervals", "days", "revenue_aud",
            "revenue_per_day_aud", "cleared_share", "generator_bid_share",
            "violations_before_shield_share", "violations_after_shield", "paper_figure",
            "authors_code_revenue_per_day", "wall_time_s")
    print(json.dumps({k: s[k] for k in keys}, indent=2))
    print(f"outputs in {Path(args.out).resolve()}")
    return 0


def _service_config(args: argparse.Namespace):
    """The scenario config with the command line's network and clock overrides applied."""
    from datetime import datetime

    import msgspec

    from pricemaker.config import ConfigError, load_config

    overrides = {"accounting": args.accounting} if getattr(args, "accounting", None) else {}
    config = load_config(args.config, **overrides)
    svc = config.services
    z = svc.zenoh.with_endpoints(
        mode=args.mode, listen=tuple(args.listen) if args.listen else None,
        connect=tuple(args.connect) if args.connect else None)
    changes: dict[str, object] = {}
    if args.zenoh_config:
        changes["config_file"] = str(args.zenoh_config)
    if args.user:
        changes["user"], changes["password"] = args.user, args.password
    if args.lease_ms:
        changes["lease_ms"] = args.lease_ms
    clock = svc.clock
    for field, value in (("mode", args.clock), ("gate_timeout_s", args.gate_timeout_s),
                         ("speed", args.speed), ("start_timeout_s", args.start_timeout_s)):
        if value is not None:
            clock = msgspec.structs.replace(clock, **{field: value})
    try:
        z = msgspec.convert(msgspec.to_builtins(msgspec.structs.replace(z, **changes)),
                            type(z))
        svc = msgspec.structs.replace(svc, zenoh=z, clock=clock)
        top: dict[str, object] = {"services": svc}
        if getattr(args, "seed", None) is not None:
            top["seed"] = args.seed
        config = msgspec.convert(msgspec.to_builtins(
            msgspec.structs.replace(config, **top), builtin_types=(datetime,)), type(config))
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{args.config}: {exc}") from exc
    return config


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _emulator(args: argparse.Namespace) -> int:
    from market_emulator.service import run_emulator
    from pricemaker.services import install_stop_handlers

    config = _service_config(args)
    stop = install_stop_handlers()
    result = run_emulator(config, args.out, stop=stop, figures=not args.no_figures,
                          controller=args.controller)
    s = result.summary
    svc = s["service"]
    print(f"emulator: {s['intervals']} intervals, revenue {s['revenue_per_day_aud']:.2f} $/day, "
          f"{svc['bids_rejected_total']} bids rejected, {svc['intervals_without_bid']} "
          f"intervals without a bid; peak RSS {_peak_rss_mb():.0f} MB; outputs in "
          f"{Path(args.out).resolve()}")
    return 0 if result.complete else (stop.exit_code or 1)


def _bidder(args: argparse.Namespace) -> int:
    from bidder.service import BidderService
    from pricemaker.services import install_stop_handlers

    config = _service_config(args)
    stop = install_stop_handlers()
    stats = BidderService(config, args.controller, stop=stop, exit_on_finish=args.exit_on_finish,
                          learning=args.learning, weights_timeout_s=args.weights_timeout_s,
                          resend_s=args.resend_s).run()
    import numpy as np

    ms = np.asarray(stats.decide_s) * 1e3
    timing = (f"; state in to bid out p50 {np.median(ms):.3f} ms, p99 "
              f"{np.percentile(ms, 99):.3f} ms" if ms.size else "")
    print(f"bidder: {stats.bids_sent} bids sent over {len(stats.epochs)} epoch(s); "
          f"market rejections {dict(stats.market_errors)}; bad input {dict(stats.bad_input)}"
          f"{timing}; peak RSS {_peak_rss_mb():.0f} MB")
    from pricemaker.simulate import LEARNED_CONTROLLERS

    if args.controller in LEARNED_CONTROLLERS:
        print(f"bidder: {stats.transitions_sent} transitions sent ({stats.transitions_acked} "
              f"acknowledged, {stats.transitions_resent} resent); {stats.weights_loaded} weights "
              f"loaded, rejected {dict(stats.weights_rejected)}, {stats.weights_timeouts} "
              f"timeouts")
    return stop.exit_code if stop.is_set() else 0


def _trainer(args: argparse.Namespace) -> int:
    from pricemaker.services import install_stop_handlers
    from trainer.service import TrainerService

    config = _service_config(args)
    stop = install_stop_handlers()
    agents = tuple(a for a in (args.agents or "").split(",") if a) or None
    stats = TrainerService(config, stop=stop, publish_every=args.publish_every,
                           checkpoint=args.checkpoint, checkpoint_every=args.checkpoint_every,
                           agents=agents, shared=args.policy == "shared").run()
    import numpy as np

    ms = np.asarray(stats.update_s) * 1e3
    timing = f"; update p50 {np.median(ms):.2f} ms" if ms.size else ""
    print(f"trainer: {stats.learned} transitions learned, {stats.duplicates} duplicates, "
          f"rejected {dict(stats.rejected)}, resumed at {stats.resumed_version}{timing}; "
          f"{stats.learned / max(sum(stats.update_s), 1e-9):.0f} updates/s of learning; "
          f"peak RSS {_peak_rss_mb():.0f} MB")
    return stop.exit_code if stop.is_set() else 0


def _view(args: argparse.Namespace) -> int:
    from pricemaker.services import install_stop_handlers
    from viewer.service import ViewService
    from viewer.sink import RerunTarget, TargetError

    config = _service_config(args)
    try:
        target = RerunTarget.parse(args.rerun, args.out / "recording.rrd")
    except TargetError as exc:
        print(f"pricemaker view: error: {exc}", file=sys.stderr)
        return 2
    if args.nice:
        # On a machine with as many cores as the loop has processes, the view yields: the
        # loop's intervals per second are what matter; the view catches up from its buffers.
        os.nice(args.nice)
    stop = install_stop_handlers()
    svc = ViewService(config, target, stop=stop, label=args.label,
                      exit_on_finish=args.exit_on_finish, baseline=args.baseline,
                      flush_s=args.flush_s, ready_file=args.ready_file)
    if target.kind == "serve-web":
        print("view: web viewer at http://127.0.0.1:"
              f"{target.arg or 9090} (open it in a browser)", flush=True)
    s = svc.run()
    print(f"view: {args.label}, {s.samples} samples, {s.rows_sent} rows in {s.flushes} flushes "
          f"to {s.target}; missed {s.missed or 0}, rejected {s.rejected or 0}, "
          f"Rerun errors {s.sink_errors}; peak RSS {_peak_rss_mb():.0f} MB")
    return stop.exit_code if stop.is_set() else 0


def _feed(args: argparse.Namespace) -> int:
    from datetime import datetime, timedelta

    from market_emulator.feed_service import STATE_FILE, FeedService
    from market_emulator.nemweb import DirectorySource, NemwebClient
    from pricemaker.services import install_stop_handlers

    config = _service_config(args)
    f = config.feed
    live = args.source.startswith(("http://", "https://"))
    if live:
        min_stamp = None
        state = args.out / STATE_FILE
        if state.exists():  # a restart: only reports from about where it stopped
            import json

            last = datetime.fromisoformat(json.loads(state.read_text())["last_end"])
            min_stamp = (last - timedelta(days=1)).strftime("%Y%m%d%H%M")
        source = NemwebClient(base_url=args.source, prefix=args.report or f.report,
                              timeout_s=f.timeout_s, attempts=f.attempts, backoff_s=f.backoff_s,
                              seed=config.seed, backfill=args.backfill, min_stamp=min_stamp)
    else:
        directory = Path(args.source)
        if not directory.is_dir():
            print(f"pricemaker feed: error: {directory} is neither a URL nor a directory",
                  file=sys.stderr)
            return 2
        source = DirectorySource(directory)
    stop = install_stop_handlers()
    svc = FeedService(config, source, args.out, live=live, region=args.region, stop=stop,
                      max_intervals=args.max_intervals, poll_s=args.poll_s)
    s = svc.run()
    print(f"feed {svc.region}: {s.intervals} intervals settled in SHADOW (+{s.observed_only} "
          f"observed only), shadow revenue {s.shadow_revenue_aud:.2f} $; {s.files_read} "
          f"files, {len(s.files_rejected)} rejected, rows rejected {dict(s.rows_rejected)}, "
          f"{s.duplicates} duplicates, {s.late} late, {len(s.gaps)} gaps; outputs in "
          f"{args.out.resolve()}")
    return stop.exit_code if stop.is_set() else 0


def _heldout(args: argparse.Namespace) -> int:
    from pricemaker.config import load_config
    from pricemaker.heldout import heldout

    config = load_config(args.config)
    out = heldout(config, args.split, args.out, controllers=tuple(args.controllers),
                  seeds=args.seeds, workers=args.workers)
    print((args.out / "heldout.md").read_text())
    print(f"heldout.json and heldout.md in {args.out.resolve()}")
    return 0 if out else 1


def _sweep(args: argparse.Namespace) -> int:
    from pricemaker.config import load_config
    from pricemaker.sweep import sweep

    config = load_config(args.config)
    rows = sweep(config, args.out, regions=tuple(args.regions), powers_mw=tuple(args.power_mw),
                 durations_h=tuple(args.duration_h), controllers=tuple(args.controllers),
                 workers=args.workers)
    for r in rows:
        print(f"{r['region']} {r['power_mw']:6.0f} MW {r['duration_h']:5.2f} h "
              f"{r['controller']:16s} {r['revenue_per_day_aud']:10,.0f} $/day "
              f"({r['ratio_to_oracle']:.0%} of oracle)")
    print(f"sweep.csv and sweep-<region>.png in {args.out.resolve()}")
    return 0


def _players(args: argparse.Namespace) -> int:
    from pricemaker.config import load_config
    from pricemaker.players import players_report

    players_report(load_config(args.config), load_config(args.fleet_config), args.out,
                   tuple(args.regions))
    print((args.out / "players.md").read_text())
    return 0


def _router(args: argparse.Namespace) -> int:
    from gateway.session import ZenohConfig, open_session
    from pricemaker.services import install_stop_handlers

    cfg = ZenohConfig(mode="router", listen=tuple(args.listen or ()),
                      config_file=str(args.zenoh_config) if args.zenoh_config else None,
                      credentials_file=str(args.credentials.resolve()) if args.credentials else None)
    stop = install_stop_handlers()
    with open_session(cfg):
        print(f"router listening on {', '.join(args.listen or ['(config file)'])}", flush=True)
        stop.wait()
    return 0


def _run(args: argparse.Namespace) -> int:
    from pricemaker.config import load_config
    from pricemaker.services import RunFailed, run_loop

    load_config(args.config)  # fail here, with the reason, before any process starts
    extra: list[str] = []
    if args.accounting:
        extra += ["--accounting", args.accounting]
    for flag in ("clock", "gate_timeout_s", "speed"):
        value = getattr(args, flag)
        if value is not None:
            extra += [f"--{flag.replace('_', '-')}", str(value)]
    base = load_config(args.config, **({"accounting": args.accounting} if args.accounting
                                       else {}))
    view_words, web = _run_view_target(args)
    first_seed = base.seed if args.seed is None else args.seed
    seeds = list(range(first_seed, first_seed + args.seeds))
    per_seed: dict[int, dict] = {}
    oracle = None
    outputs: dict = {}
    for seed in seeds:
        out_dir = args.out if len(seeds) == 1 else args.out / f"seed-{seed}"
        try:
            outputs = run_loop(args.config, args.controllers, out_dir,
                               extra_args=[*extra, "--seed", str(seed)],
                               verbose=args.verbose, figures=not args.no_figures,
                               view=view_words)
        except RunFailed as exc:
            print(f"pricemaker run: {exc}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("pricemaker run: interrupted; services stopped", file=sys.stderr)
            return 130
        if not args.no_report:
            import msgspec

            from market_emulator.oracle import solve_oracle
            from market_emulator.scenario import build_scenario
            from pricemaker.report import write_report

            config = msgspec.structs.replace(base, seed=seed)
            if oracle is None:
                oracle = solve_oracle(build_scenario(config), 1.25)
            per_seed[seed] = write_report(config, out_dir, list(args.controllers),
                                          oracle=oracle)
    if not args.no_report:
        if len(seeds) > 1:
            from pricemaker.report import write_seeds_report

            comparison = write_seeds_report(base, args.out, per_seed)
        else:
            comparison = per_seed[seeds[0]]
        print(json.dumps({k: v for k, v in comparison.items() if k != "per_seed"}, indent=2)[:4000])
        print(f"report in {(args.out / 'report.md').resolve()}")
    if web is not None:
        _serve_until_stopped(web)
    for name, out in outputs.items():
        s = json.loads((out / "summary.json").read_text())
        keys = ("intervals", "revenue_per_day_aud", "cleared_share", "generator_bid_share",
                "violations_after_shield", "paper_figure", "wall_time_s")
        print(json.dumps({"controller": name, **{k: s[k] for k in keys},
                          "service": s["service"]}, indent=2))
        print(f"outputs in {out.resolve()}")
    return 0


def _run_view_target(args: argparse.Namespace):
    """The views' ``--rerun`` words for ``pricemaker run`` (None: no view), and a web
    viewer process when one is served for the whole run.

    One viewer for every loop of the run: ``spawn`` starts it here and each loop's view
    connects to it; ``serve-web`` starts Rerun's web viewer here (it stays up after the
    run until Ctrl-C, so the recording can still be looked at)."""
    import subprocess

    from viewer.sink import RerunTarget, TargetError

    if args.no_view:
        return None, None
    try:
        target = RerunTarget.parse(args.rerun, Path("recording.rrd"))
    except TargetError as exc:
        raise SystemExit(f"pricemaker run: error: {exc}") from exc
    if not args.rerun and target.kind == "save":
        return [], None  # each loop saves DIR/<controller>/recording.rrd
    if target.kind == "spawn":
        import rerun as rr

        rr.spawn(connect=False, hide_welcome_screen=True)
        return ["connect", "rerun+http://127.0.0.1:9876/proxy"], None
    if target.kind == "serve-web":
        from pricemaker.services import free_tcp_port

        web_port = int(target.arg or 9090)
        grpc_port = free_tcp_port()
        proc = subprocess.Popen([str(Path(sys.executable).with_name("rerun")), "--serve-web",
                                 "--port", str(grpc_port), "--web-viewer-port", str(web_port)])
        url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        print(f"pricemaker run: web viewer at http://127.0.0.1:{web_port}/?url={url}",
              flush=True)
        return ["connect", url], proc
    return target.words(), None


def _serve_until_stopped(proc) -> None:
    print("pricemaker run: done; the web viewer stays up until Ctrl-C", flush=True)
    try:
        proc.wait()
    except KeyboardInterrupt:
        proc.terminate()
        proc.wait(10)


def _network_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, type=Path)
    p.add_argument("--controller", default="mpc")
    p.add_argument("--accounting", choices=("corrected", "faithful"), default=None)
    p.add_argument("--mode", choices=("peer", "client", "router"), default=None,
                   help="Zenoh mode (default: the config's, peer)")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-config", type=Path, default=None,
                   help="Zenoh JSON5 file (authentication, access control)")
    p.add_argument("--user", default=None, help="Zenoh user (user-password authentication)")
    p.add_argument("--password", default=None)
    p.add_argument("--lease-ms", type=int, default=None)
    p.add_argument("--seed", type=int, default=None, help="override the config's seed")
    _clock_args(p)


def _clock_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--clock", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--gate-timeout-s", type=float, default=None)
    p.add_argument("--speed", type=float, default=None, help="real-time speed factor")
    p.add_argument("--start-timeout-s", type=float, default=None)


def _rerun_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rerun", nargs="+", metavar="HOW", default=None,
                   help="where the live view goes: save FILE.rrd | spawn (a local viewer) | "
                        "connect URL (a viewer elsewhere) | serve-web [PORT] (a web viewer); "
                        "default: spawn with a display, else save DIR/recording.rrd")


def _parser() -> argparse.ArgumentParser:
    from pricemaker.simulate import CONTROLLERS, PAPER_CONTROLLERS

    p = argparse.ArgumentParser(prog="pricemaker", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="command", required=True)

    data = sub.add_parser("data", help="the AEMO dataset")
    data_sub = data.add_subparsers(dest="data_command", required=True)
    build = data_sub.add_parser("build", help="build the compact dataset from PUBLIC_PRICES reports")
    build.add_argument("--source", required=True, type=Path,
                       help="directory of PUBLIC_PRICES_*.zip (or .CSV) reports")
    build.add_argument("--out", type=Path, default=None,
                       help="output file (default: the dataset shipped in the package)")
    build.set_defaults(func=_data_build)

    sim = sub.add_parser("simulate", help="run a scenario in one process")
    sim.add_argument("--config", required=True, type=Path)
    sim.add_argument("--controller", required=True, choices=CONTROLLERS)
    sim.add_argument("--out", required=True, type=Path, help="output directory")
    sim.add_argument("--accounting", choices=("corrected", "faithful"), default=None,
                     help="override the config's accounting")
    sim.add_argument("--seed", type=int, default=None, help="override the config's seed")
    sim.add_argument("--no-figures", action="store_true")
    sim.add_argument("--no-progress", action="store_true")
    sim.set_defaults(func=_simulate)

    run = sub.add_parser("run", help="the loop as separate processes: emulator and bidder")
    run.add_argument("--config", required=True, type=Path)
    run.add_argument("--controllers", nargs="+", default=list(PAPER_CONTROLLERS),
                     choices=CONTROLLERS, help="default: the paper's, mpc and supervised_ac")
    run.add_argument("--no-report", action="store_true",
                     help="skip comparison.json, report.md and the oracle")
    run.add_argument("--seeds", type=int, default=1,
                     help="run N seeds (seed, seed+1, ...) into DIR/seed-<n>/ and report "
                          "mean and spread")
    run.add_argument("--seed", type=int, default=None, help="the first seed (default: the "
                                                            "config's)")
    run.add_argument("--out", required=True, type=Path, help="output directory (one per controller)")
    run.add_argument("--accounting", choices=("corrected", "faithful"), default=None)
    run.add_argument("--no-figures", action="store_true")
    run.add_argument("--no-view", action="store_true", help="run without the live view")
    _rerun_args(run)
    p_clock = run.add_argument_group("clock")
    p_clock.add_argument("--clock", choices=("lockstep", "realtime"), default=None)
    p_clock.add_argument("--gate-timeout-s", type=float, default=None)
    p_clock.add_argument("--speed", type=float, default=None)
    run.set_defaults(func=_run)

    emu = sub.add_parser("emulator", help="the market emulator service")
    _network_args(emu)
    emu.add_argument("--out", required=True, type=Path)
    emu.add_argument("--no-figures", action="store_true")
    emu.set_defaults(func=_emulator)

    bid = sub.add_parser("bidder", help="the bidder service")
    _network_args(bid)
    bid.add_argument("--exit-on-finish", action="store_true",
                     help="exit once the market reports the run finished")
    bid.add_argument("--learning", choices=("strict", "async"), default="strict",
                     help="supervised_ac: strict waits, each interval, for the weights that "
                          "include every earlier transition; async acts on the latest")
    bid.add_argument("--weights-timeout-s", type=float, default=30.0)
    bid.add_argument("--resend-s", type=float, default=5.0,
                     help="resend a transition the trainer has not acknowledged after this long")
    bid.set_defaults(func=_bidder)

    tr = sub.add_parser("trainer", help="the supervised_ac trainer service")
    _network_args(tr)
    tr.add_argument("--checkpoint", type=Path, default=None,
                    help="checkpoint file (resumed from when it exists)")
    tr.add_argument("--checkpoint-every", type=int, default=500)
    tr.add_argument("--publish-every", type=int, default=1,
                    help="publish the weights every N updates (strict mode needs 1)")
    tr.add_argument("--agents", default=None,
                    help="comma-separated agent ids to learn for (default: the config's)")
    tr.add_argument("--policy", choices=("shared", "per_agent"), default="per_agent",
                    help="with several agents: one policy for all, or one each")
    tr.set_defaults(func=_trainer)

    view = sub.add_parser("view", help="the live view: the gateway keys into Rerun")
    _network_args(view)
    _rerun_args(view)
    view.add_argument("--out", type=Path, default=Path("runs/view"),
                      help="where the default recording goes (DIR/recording.rrd)")
    view.add_argument("--label", default="running",
                      help="the running controller's name in the view")
    view.add_argument("--baseline", type=Path, default=None,
                      help="an earlier run's intervals.csv: its cumulative revenue is shown too")
    view.add_argument("--exit-on-finish", action="store_true",
                      help="exit once the market reports the run finished")
    view.add_argument("--flush-s", type=float, default=1.0,
                      help="how often rows are sent to Rerun")
    view.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    view.add_argument("--nice", type=int, default=10,
                      help="lower the view's CPU priority by this much (0: not at all)")
    view.set_defaults(func=_view)

    feed = sub.add_parser("feed", help="the real market (AEMO NEMWEB) on the market's keys, "
                                       "bids settled in shadow")
    _network_args(feed)
    feed.add_argument("--source", required=True,
                      help="a NEMWEB base URL (live, e.g. https://nemweb.com.au) or a directory "
                           "of archived reports (replay)")
    feed.add_argument("--out", required=True, type=Path,
                      help="intervals.csv, summary.json and the restart state")
    feed.add_argument("--region", default=None, help="NEM region (default: the config's)")
    feed.add_argument("--report", choices=("PUBLIC_DISPATCHIS_", "PUBLIC_PRICES_"),
                      default=None, help="live: which report to follow (default: the config's)")
    feed.add_argument("--backfill", type=int, default=12,
                      help="live, first start: take only the newest N listed reports")
    feed.add_argument("--max-intervals", type=int, default=None,
                      help="stop after settling N intervals")
    feed.add_argument("--poll-s", type=float, default=None,
                      help="live: seconds between listing polls (default: the config's)")
    feed.set_defaults(func=_feed)

    from datetime import datetime

    from pricemaker.heldout import LEARNING, REFERENCE

    ho = sub.add_parser("heldout", help="learn on the first months, freeze, evaluate on the rest")
    ho.add_argument("--config", required=True, type=Path)
    ho.add_argument("--split", type=datetime.fromisoformat,
                    default=datetime(2018, 8, 1), help="end of the training span (NEM time)")
    ho.add_argument("--controllers", nargs="+", default=list(LEARNING + REFERENCE),
                    choices=CONTROLLERS)
    ho.add_argument("--seeds", type=int, default=3, help="seeds per learned controller")
    ho.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    ho.add_argument("--out", required=True, type=Path)
    ho.set_defaults(func=_heldout)

    sw = sub.add_parser("sweep", help="market-power sweep: battery sizes x regions")
    sw.add_argument("--config", required=True, type=Path)
    sw.add_argument("--regions", nargs="+", default=["SA1"],
                    choices=("NSW1", "QLD1", "SA1", "TAS1", "VIC1"))
    sw.add_argument("--power-mw", nargs="+", type=float, default=[50, 100, 300, 600])
    sw.add_argument("--duration-h", nargs="+", type=float, default=[1.0, 3.43],
                    help="hours of energy at full power (the paper's battery: 3.43)")
    sw.add_argument("--controllers", nargs="+", choices=CONTROLLERS,
                    default=["mpc", "mpc_pm_known", "mpc_pm_learned"])
    sw.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    sw.add_argument("--out", required=True, type=Path)
    sw.set_defaults(func=_sweep)

    pl = sub.add_parser("players", help="the other players' prices against AEMO's real RRP")
    pl.add_argument("--config", type=Path, default=Path("configs/paper.yaml"),
                    help="the fixed-offer scenario (its span is used)")
    pl.add_argument("--fleet-config", type=Path, default=Path("configs/fleet.yaml"))
    pl.add_argument("--regions", nargs="+", default=["NSW1", "QLD1", "SA1", "TAS1", "VIC1"])
    pl.add_argument("--out", required=True, type=Path)
    pl.set_defaults(func=_players)

    router = sub.add_parser("router", help="a Zenoh router (for runs across hosts)")
    router.add_argument("--listen", action="append")
    router.add_argument("--zenoh-config", type=Path, default=None,
                        help="Zenoh JSON5 file, e.g. configs/zenoh/router-acl.json5")
    router.add_argument("--credentials", type=Path, default=None,
                        help="user:password file for user-password authentication")
    router.set_defaults(func=_router)
    return p


_SERVICE_COMMANDS = ("run", "emulator", "bidder", "router", "trainer", "view", "feed")


def _single_threaded_numerics() -> None:
    """One thread for OpenMP and BLAS in the services (unless the user says otherwise).

    The loop alternates between two processes on a 2-core machine: OpenMP threads that
    spin-wait after proxsuite's parallel regions steal the other process's core
    (measured: 420 intervals/s with the defaults, 500 with one thread). Must run before
    numpy or proxsuite is imported."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def main(argv: Sequence[str] | None = None) -> int:
    tokens = list(sys.argv[1:] if argv is None else argv)
    if next((t for t in tokens if not t.startswith("-")), None) in _SERVICE_COMMANDS:
        _single_threaded_numerics()  # before the parser imports numpy
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from gateway.session import SessionError
    from market_emulator.dataset import DatasetError
    from pricemaker.config import ConfigError

    try:
        return int(args.func(args))
    except (ConfigError, DatasetError, SessionError) as exc:
        print(f"pricemaker: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
