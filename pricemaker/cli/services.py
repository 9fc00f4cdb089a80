"""The service subcommands, one process each: ``emulator``, ``bidder``, ``trainer``,
``view``, ``feed`` and ``router``. Each parses its flags, builds the service from the
scenario config and runs it until it finishes or SIGINT / SIGTERM stops it."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pricemaker.cli.common import (
    add_every_arg,
    add_network_args,
    add_rerun_args,
    memory_line,
    service_config,
    trader_printer,
)
from foundation.processes import install_stop_handlers


def register(sub) -> None:
    emu = sub.add_parser("emulator", help="the market emulator service")
    add_network_args(emu)
    emu.add_argument("--out", required=True, type=Path)
    again = emu.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run whose journal is in --out (after a crash or a "
                            "stop)")
    again.add_argument("--overwrite", action="store_true",
                       help="replace the outputs of an earlier run in --out")
    emu.add_argument("--no-figures", action="store_true")
    emu.add_argument("--aemo-bids", action="store_true",
                     help="also write every bid that counted in AEMO's BIDDAYOFFER_D / "
                          "BIDPEROFFER_D layout into OUT/aemo_bids/ (docs/feed.md)")
    emu.set_defaults(func=emulator_command)

    bid = sub.add_parser("bidder", help="the bidder service")
    add_network_args(bid)
    bid.add_argument("--exit-on-finish", action="store_true",
                     help="exit once the market reports the run finished and every "
                           "trainer has gone (its final weights drawn; at most 10 s)")
    bid.add_argument("--learning", choices=("strict", "async"), default="strict",
                     help="supervised_ac: strict waits, each interval, for the weights that "
                          "include every earlier transition; async acts on the latest")
    bid.add_argument("--weights-timeout-s", type=float, default=30.0)
    bid.add_argument("--resend-s", type=float, default=5.0,
                     help="resend a transition the trainer has not acknowledged after this long")
    bid.add_argument("--query-weights-s", type=float, default=0.5,
                     help="strict: ask the trainer for its current weights when neither its "
                          "action nor the weights came within this long")
    bid.add_argument("--no-market-s", type=float, default=120.0,
                     help="warn when no market is heard for this long (with --exit-on-finish: "
                          "give up and exit 1)")
    bid.set_defaults(func=bidder_command)

    tr = sub.add_parser("trainer", help="the trainer service of a learned controller "
                                        "(--controller supervised_ac, residual_ac, ...)")
    add_network_args(tr)
    tr.add_argument("--checkpoint", type=Path, default=None,
                    help="checkpoint file (resumed from when it exists)")
    tr.add_argument("--checkpoint-every", type=int, default=500)
    tr.add_argument("--publish-every", type=int, default=1,
                    help="publish the weights every N updates, and at the end; a query "
                         "gets the current ones (a strict bidder of the paper learner acts "
                         "on the trainer's actions and asks when one is missing; the "
                         "residual learner's strict bidder needs 1)")
    tr.add_argument("--agents", default=None,
                    help="comma-separated agent ids to learn for (default: the config's)")
    tr.add_argument("--policy", choices=("shared", "per_agent"), default="per_agent",
                    help="with several agents: one policy for all, or one each")
    tr.set_defaults(func=trainer_command)

    view = sub.add_parser("view", help="the live view: the gateway keys into Rerun")
    add_network_args(view)
    add_rerun_args(view)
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
    view.add_argument("--window", type=int, default=0,
                      help="show the last N intervals up to the cursor (0: the whole run)")
    view.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    view.add_argument("--price-range", type=float, nargs=2, default=None,
                      metavar=("LO", "HI"),
                      help="the price panel's range, $/MWh (default: the fixed offers' "
                           "span, or -100 500 on real prices): a price beyond it is marked "
                           "at the edge and its value told in Events")
    view.add_argument("--learns", choices=("none", "model", "value", "policy"),
                      default="policy",
                      help="what the running controller learns: the learning panels are "
                           "shown for a policy learner only")
    view.add_argument("--supervisor", default="",
                      help="the learner's supervisor, named on its revenue line")
    view.add_argument("--nice", type=int, default=10,
                      help="lower the view's CPU priority by this much (0: not at all)")
    view.set_defaults(func=view_command)

    feed = sub.add_parser("feed", help="the real market (AEMO NEMWEB) on the market's keys, "
                                       "bids settled in shadow")
    add_network_args(feed, controller=False)
    feed.add_argument("--source", required=True,
                      help="a NEMWEB base URL (live, e.g. https://nemweb.com.au) or a directory "
                           "of archived reports (replay)")
    feed.add_argument("--forecast-source", default=None,
                      help="feed.forecast: predispatch: where the PUBLIC_PREDISPATCHIS reports "
                           "come from, a NEMWEB base URL or a directory (default: --source)")
    feed.add_argument("--out", required=True, type=Path,
                      help="intervals.csv, summary.json and the restart state")
    feed.add_argument("--region", default=None, help="NEM region (default: the config's)")
    feed.add_argument("--report",
                      choices=("PUBLIC_DISPATCHIS_", "PUBLIC_PRICES_", "PUBLIC_TRADINGIS_"),
                      default=None, help="live: which report to follow (default: the config's)")
    feed.add_argument("--backfill", type=int, default=12,
                      help="live, first start: take only the newest N listed reports")
    feed.add_argument("--max-intervals", type=int, default=None,
                      help="stop after settling N intervals")
    feed.add_argument("--poll-s", type=float, default=None,
                      help="live: seconds between listing polls (default: the config's)")
    add_every_arg(feed)
    feed.set_defaults(func=feed_command)

    router = sub.add_parser("router", help="a Zenoh router (for runs across hosts)")
    router.add_argument("--listen", action="append",
                        help=f"endpoint to listen on (repeatable; default {ROUTER_DEFAULT_LISTEN}, "
                             "loopback only: tcp/0.0.0.0:7447 accepts other hosts)")
    router.add_argument("--zenoh-config", type=Path, default=None,
                        help="Zenoh JSON5 file, e.g. configs/zenoh/router-acl.json5")
    router.add_argument("--credentials", type=Path, default=None,
                        help="user:password file for user-password authentication")
    router.set_defaults(func=router_command)


def emulator_command(args: argparse.Namespace) -> int:
    from bidder.registry import SPECS, describe
    from market_emulator.service import EmulatorService
    from pricemaker.simulate import SimulationResult, write_outputs

    from foundation.records import JOURNAL, journal_stamp
    from pricemaker.outputs import prepare_out

    config = service_config(args)
    stamp = journal_stamp(args.out / JOURNAL)
    prepare_out(args.out, resume=args.resume, overwrite=args.overwrite, journal=JOURNAL,
                outputs=("intervals.csv", "summary.json", "figures", stamp.name, "aemo_bids"))
    stop = install_stop_handlers()
    emulator = EmulatorService(config, stop=stop, journal=args.out / JOURNAL,
                               resume=args.resume, controller=args.controller,
                               aemo_bids=args.out if args.aemo_bids else None)
    from market_emulator.aemo_bids import AemoBidsError

    try:
        result = emulator.run()
    except AemoBidsError as exc:
        print(f"pricemaker emulator: error: {exc}", file=sys.stderr)
        return 2
    if args.controller in SPECS:
        result.summary.update(describe(args.controller))
    # Also when stopped: what was cleared is written, marked incomplete.
    write_outputs(args.out, SimulationResult(result.scenario, None, result.records,
                                             result.summary), figures=not args.no_figures)
    if result.complete:
        (args.out / JOURNAL).unlink(missing_ok=True)  # intervals.csv holds it all now
        stamp.unlink(missing_ok=True)
    s = result.summary
    svc = s["service"]
    print(f"emulator: {s['intervals']} intervals, revenue {s['revenue_per_day_aud']:.2f} $/day, "
          f"{svc['bids_rejected_total']} bids rejected, {svc['intervals_without_bid']} "
          f"intervals without a bid; {memory_line()}; outputs in "
          f"{Path(args.out).resolve()} (pid {os.getpid()})")
    if emulator.failure:
        print(f"pricemaker emulator: error: {emulator.failure}; what was cleared is in "
              f"{args.out} (resume with --resume once there is room)", file=sys.stderr)
        return 1
    if not result.complete:
        print(f"emulator: stopped after {s['intervals']} intervals; `pricemaker emulator "
              f"--resume --out {args.out}` continues the run", file=sys.stderr)
    return 0 if result.complete else (stop.exit_code or 1)


def bidder_command(args: argparse.Namespace) -> int:
    import numpy as np

    from bidder.registry import LEARNED_CONTROLLERS
    from bidder.service import BidderService

    config = service_config(args)
    stop = install_stop_handlers()
    stats = BidderService(config, args.controller, stop=stop, exit_on_finish=args.exit_on_finish,
                          learning=args.learning, weights_timeout_s=args.weights_timeout_s,
                          resend_s=args.resend_s, no_market_s=args.no_market_s,
                          query_weights_s=args.query_weights_s).run()
    ms = np.asarray(stats.decide_s) * 1e3
    timing = (f"; state in to bid out p50 {np.median(ms):.3f} ms, p99 "
              f"{np.percentile(ms, 99):.3f} ms" if ms.size else "")
    late = f" ({stats.late_bids} after their gate closed)" if stats.late_bids else ""
    print(f"bidder: {stats.bids_sent} bids sent{late} over {len(stats.epochs)} epoch(s); "
          f"market rejections {dict(stats.market_errors)}; bad input {dict(stats.bad_input)}"
          f"{timing}; {memory_line()}")
    if args.controller in LEARNED_CONTROLLERS:
        print(f"bidder: {stats.transitions_sent} transitions sent ({stats.transitions_acked} "
              f"acknowledged, {stats.transitions_resent} resent); {stats.weights_loaded} weights "
              f"loaded, rejected {dict(stats.weights_rejected)}, {stats.weights_timeouts} "
              f"timeouts, {stats.weights_queries} queries; {stats.actions_used} acts on the "
              f"trainer's action ({stats.actions_asked} asked for), refused "
              f"{dict(stats.actions_refused)}; torch "
              f"{'loaded' if 'torch' in sys.modules else 'never loaded'}")
    if stats.refused_market:
        print(f"pricemaker bidder: error: {stats.refused_market}", file=sys.stderr)
        return 2
    if stats.no_market:
        print(f"pricemaker bidder: error: no market heard in {args.no_market_s:.0f} s "
              "(the run may have ended, or nothing listens at the address)", file=sys.stderr)
        return 1
    if args.exit_on_finish and not stats.finished:
        # (`pricemaker run` reads exit 0 as "saw the run finish")
        return stop.exit_code or 1
    return stop.exit_code if stop.is_set() else 0


def trainer_command(args: argparse.Namespace) -> int:
    import numpy as np

    from trainer.service import TrainerService

    config = service_config(args)
    stop = install_stop_handlers()
    agents = tuple(a for a in (args.agents or "").split(",") if a) or None
    stats = TrainerService(config, stop=stop, publish_every=args.publish_every,
                           checkpoint=args.checkpoint, checkpoint_every=args.checkpoint_every,
                           agents=agents, shared=args.policy == "shared",
                           controller=args.controller).run()
    ms = np.asarray(stats.update_s) * 1e3
    timing = f"; update p50 {np.median(ms):.2f} ms" if ms.size else ""
    if stats.publish_s:
        timing += f", action, weights out p50 each {np.median(stats.publish_s) * 1e3:.2f} ms"
    print(f"trainer: {stats.learned} transitions learned, {stats.duplicates} duplicates, "
          f"rejected {dict(stats.rejected)}, resumed at {stats.resumed_version}, "
          f"{stats.actions_answered} action queries answered{timing}; "
          f"{stats.learned / max(sum(stats.update_s), 1e-9):.0f} updates/s of learning; "
          f"{memory_line()}")
    return stop.exit_code if stop.is_set() else 0


def view_command(args: argparse.Namespace) -> int:
    from viewer.service import ViewService
    from viewer.sink import RerunTarget, TargetError

    config = service_config(args)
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
                      flush_s=args.flush_s, ready_file=args.ready_file, window=args.window,
                      web_listen=args.web_listen, learning=args.learns == "policy",
                      supervisor=args.supervisor,
                      **({"price_range": tuple(args.price_range)} if args.price_range else {}))
    if target.kind == "serve-web":
        host = "127.0.0.1" if args.web_listen in ("0.0.0.0", "::") else args.web_listen
        print(f"view: web viewer at http://{host}:{target.arg or 9090} (open it in a browser; "
              f"listening on {args.web_listen})", flush=True)
    s = svc.run()
    print(f"view: {args.label}, {s.samples} samples, {s.rows_sent} rows in {s.flushes} flushes "
          f"to {s.target}; missed {s.missed or 0}, rejected {s.rejected or 0}, "
          f"Rerun errors {s.sink_errors}; CPU {s.cpu_s:.2f} s after ready, {s.wakeups} "
          f"wake-ups; {memory_line()}")
    return stop.exit_code if stop.is_set() else 0


def feed_command(args: argparse.Namespace) -> int:
    from datetime import UTC, datetime, timedelta

    from market_emulator.feed_service import (
        NEM_TIME,
        STATE_FILE,
        FeedService,
        FeedStateError,
        load_feed_state,
    )
    from market_emulator.nemweb import DirectorySource, NemwebClient
    from market_emulator.predispatch import FORECAST_PREFIX

    config = service_config(args)
    f = config.feed
    live = args.source.startswith(("http://", "https://"))
    try:  # checked before anything is fetched or published
        state = load_feed_state(args.out / STATE_FILE, config.battery,
                                now=datetime.now(UTC).replace(tzinfo=None) + NEM_TIME)
    except FeedStateError as exc:
        print(f"pricemaker feed: error: {exc}", file=sys.stderr)
        return 2
    if live:
        min_stamp = None
        if state is not None:  # a restart: only reports from about where it stopped
            last = datetime.fromisoformat(state["last_end"])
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
        source = DirectorySource(directory, exclude=(FORECAST_PREFIX,) if f.forecast ==
                                 "predispatch" else ())
    forecasts = None
    if f.forecast == "predispatch":
        where = args.forecast_source or args.source
        if where.startswith(("http://", "https://")):
            # The newest runs only: a bid uses the latest run published before its gate.
            forecasts = NemwebClient(base_url=where, prefix=FORECAST_PREFIX,
                                     timeout_s=f.timeout_s, attempts=f.attempts,
                                     backoff_s=f.backoff_s, seed=config.seed, backfill=4,
                                     min_stamp=min_stamp if live else None)
        elif Path(where).is_dir():
            forecasts = DirectorySource(Path(where), prefix=FORECAST_PREFIX)
        else:
            print(f"pricemaker feed: error: --forecast-source {where} is neither a URL nor a "
                  "directory", file=sys.stderr)
            return 2
    stop = install_stop_handlers()
    svc = FeedService(config, source, args.out, live=live, region=args.region, stop=stop,
                      max_intervals=args.max_intervals, poll_s=args.poll_s,
                      on_interval=trader_printer(args.every), forecast_source=forecasts)
    from market_emulator.aemo_bids import AemoBidsError

    try:
        s = svc.run()
    except AemoBidsError as exc:
        print(f"pricemaker feed: error: {exc}", file=sys.stderr)
        return 2
    print(f"feed {svc.region}: {s.intervals} intervals settled in SHADOW (+{s.observed_only} "
          f"observed only), shadow revenue {s.shadow_revenue_aud:.2f} $; {s.files_read} "
          f"files, {len(s.files_rejected)} rejected, rows rejected {dict(s.rows_rejected)}, "
          f"{s.duplicates} duplicates, {s.late} late, {len(s.gaps)} gaps; outputs in "
          f"{args.out.resolve()}")
    fr = svc.forecast_reports()
    if fr is not None:
        print(f"pre-dispatch: {fr['files_read']} files, {len(fr['files_rejected'])} rejected, "
              f"{fr['runs']} runs kept, {fr['duplicate_runs']} duplicates; "
              f"{fr.get('fallback_intervals', 0)} intervals forecast by the fallback "
              f"({config.feed.forecast_fallback}) for want of a run")
    return stop.exit_code if stop.is_set() else 0


ROUTER_DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEMO_SECRET_MARK = "demo-secret"
"""The shipped credentials file's passwords contain this: a router using them warns."""


def router_command(args: argparse.Namespace) -> int:
    """A Zenoh router: on loopback unless ``--listen`` says otherwise (a config file's own
    endpoints are replaced too), loud about demo credentials."""
    from gateway.session import ZenohConfig, open_session

    listen = tuple(args.listen or (ROUTER_DEFAULT_LISTEN,))
    if args.credentials is not None and args.credentials.is_file() and \
            DEMO_SECRET_MARK in args.credentials.read_text(errors="replace"):
        print(f"pricemaker router: WARNING: {args.credentials} holds the shipped DEMO "
              "credentials: anyone who has this repository can connect as any role. "
              "Replace every secret before other hosts can reach this router.",
              file=sys.stderr, flush=True)
    cfg = ZenohConfig(mode="router", listen=listen,
                      config_file=str(args.zenoh_config) if args.zenoh_config else None,
                      credentials_file=str(args.credentials.resolve()) if args.credentials else None)
    stop = install_stop_handlers()
    with open_session(cfg, runtime="zenoh-default"):  # a router forwards: Zenoh's pools
        exposed = [e for e in listen if "127.0.0.1" not in e and "[::1]" not in e
                   and "localhost" not in e]
        print(f"router listening on {', '.join(listen)}"
              f"{' (reachable from other hosts)' if exposed else ' (loopback only)'}",
              flush=True)
        stop.wait()
    return 0
