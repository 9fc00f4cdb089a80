"""``pricemaker run``: the experiment as separate processes over Zenoh (emulator, bidder,
trainer and live view per controller), then the oracle and the report; it ends with the
comparison as a table."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bidder.registry import CONTROLLERS, PAPER_CONTROLLERS, controllers_help
from pricemaker.cli.common import (
    add_clock_args,
    add_every_arg,
    add_rerun_args,
    non_negative_int,
    positive_int,
)


def register(sub) -> None:
    run = sub.add_parser("run", help="the loop as separate processes: emulator and bidder",
                         epilog=controllers_help(),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("--config", required=True, type=Path)
    run.add_argument("--controllers", nargs="+", default=list(PAPER_CONTROLLERS),
                     choices=CONTROLLERS, help="default: the paper's, mpc and supervised_ac")
    run.add_argument("--no-report", action="store_true",
                     help="skip comparison.json, report.md and the oracle")
    run.add_argument("--seeds", type=positive_int, default=1,
                     help="run N seeds (seed, seed+1, ...) into DIR/seed-<n>/ and report "
                          "mean and spread")
    run.add_argument("--seed", type=non_negative_int, default=None,
                     help="the first seed (default: the config's)")
    run.add_argument("--out", required=True, type=Path,
                     help="output directory (one per controller)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace an earlier run's outputs in --out (without it, an --out "
                          "that holds one is refused)")
    run.add_argument("--accounting", choices=("corrected", "faithful"), default=None)
    run.add_argument("--no-figures", action="store_true")
    run.add_argument("--no-view", action="store_true", help="run without the live view")
    add_rerun_args(run)
    add_clock_args(run.add_argument_group("clock"))
    run.set_defaults(func=run_command)

    from bidder.registry import FEED_CONTROLLERS, RECOMMENDED_ON_FEED as RECOMMENDED

    live = sub.add_parser("live", help="the whole live setup on the real market: feed, "
                                       "bidder, trainer (a learned controller), view",
                          epilog=controllers_help(),
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    live.add_argument("--config", required=True, type=Path)
    live.add_argument("--source", required=True,
                      help="a NEMWEB base URL (live, e.g. https://nemweb.com.au) or a "
                           "directory of archived reports (replay)")
    live.add_argument("--controller", default=RECOMMENDED, choices=FEED_CONTROLLERS,
                      help=f"default: {RECOMMENDED}, the best on the 2018 replay "
                           "(docs/feed.md)")
    live.add_argument("--out", required=True, type=Path,
                      help="the feed's intervals.csv, summary.json and restart state, the "
                           "trainer's checkpoint, the view's recording")
    live.add_argument("--resume", action="store_true",
                      help="continue the run whose state is in --out (without it, an --out "
                           "that holds one is refused)")
    for flag, kw in (("--region", {}), ("--report", {"choices": ("PUBLIC_DISPATCHIS_",
                                                                 "PUBLIC_PRICES_",
                                                                 "PUBLIC_TRADINGIS_")}),
                     ("--backfill", {"type": positive_int}),
                     ("--max-intervals", {"type": positive_int}),
                     ("--poll-s", {"type": float}), ("--forecast-source", {})):
        live.add_argument(flag, default=None, help="as `pricemaker feed`", **kw)
    add_every_arg(live)
    add_rerun_args(live)
    add_clock_args(live.add_argument_group("clock"))
    live.set_defaults(func=live_command)


def _one_viewer(target, view: tuple[str, ...], bind: str, command: str):
    """For ``spawn`` and ``serve-web``, one viewer for every loop of the run, stopped with
    it, the views connecting to it: (the viewer, the views' ``--rerun`` words); else
    (None, ``view``)."""
    if target.kind not in ("spawn", "serve-web"):
        return None, view
    from viewer.server import start_viewer

    viewer, url, web = start_viewer(target.kind, int(target.arg or 9090), bind=bind)
    if web:
        print(f"pricemaker {command}: web viewer at {web}", flush=True)
    return viewer, ("connect", url)


def run_command(args: argparse.Namespace) -> int:
    from foundation.config import load_config
    from pricemaker.experiment import Experiment, run_experiment
    from pricemaker.launch import RunFailed
    from foundation.processes import Terminated, terminate_on_sigterm
    from pricemaker.report import comparison_table
    from viewer.sink import RerunTarget, TargetError

    from pricemaker.experiment import run_outputs
    from pricemaker.outputs import prepare_out

    load_config(args.config)  # fail here, with the reason, before any process starts
    prepare_out(args.out, outputs=run_outputs(args.out), overwrite=args.overwrite)
    terminate_on_sigterm()  # SIGTERM unwinds like Ctrl-C: every child is stopped
    service_args: list[str] = []
    if args.accounting:
        service_args += ["--accounting", args.accounting]
    for flag in ("clock", "gate_timeout_s", "speed"):
        value = getattr(args, flag)
        if value is not None:
            service_args += [f"--{flag.replace('_', '-')}", str(value)]
    viewer = None
    view: tuple[str, ...] | None = None
    try:
        if not args.no_view:
            try:
                target = RerunTarget.parse(args.rerun, Path("recording.rrd"))
            except TargetError as exc:
                print(f"pricemaker run: error: {exc}", file=sys.stderr)
                return 2
            view = () if (not args.rerun and target.kind == "save") else tuple(target.words())
            viewer, view = _one_viewer(target, view, args.web_listen, "run")
        exp = Experiment(config=args.config, controllers=tuple(args.controllers), out=args.out,
                         seeds=args.seeds, first_seed=args.seed,
                         service_args=tuple(service_args), accounting=args.accounting,
                         report=not args.no_report, figures=not args.no_figures,
                         verbose=args.verbose, view=view)
        try:
            result = run_experiment(exp)
        except RunFailed as exc:
            print(f"pricemaker run: {exc}", file=sys.stderr)
            return 1
        if result.comparison is not None:
            print(comparison_table(result.comparison))
            print(f"report: {result.report.resolve()}; figures: "
                  f"{(args.out / 'figures').resolve()}")
        for name, out in result.outputs.items():
            print(f"{name}: {out.resolve()} (intervals.csv, summary.json, figures/"
                  f"{', recording.rrd' if (out / 'recording.rrd').exists() else ''})")
        if viewer is not None:
            print("pricemaker run: done; the viewer stays up until it is closed or Ctrl-C",
                  flush=True)
            viewer.wait()
        return 0
    except Terminated:
        print("pricemaker run: terminated; services stopped", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        if viewer is None or viewer.poll() is None:
            print("pricemaker run: interrupted; services stopped", file=sys.stderr)
        return 130
    finally:
        if viewer is not None:
            viewer.stop(5.0)


def live_command(args: argparse.Namespace) -> int:
    from foundation.config import load_config
    from foundation.processes import Terminated, terminate_on_sigterm
    from market_emulator.feed_service import STATE_FILE
    from pricemaker.launch import RunFailed, live_loop
    from viewer.sink import RerunTarget, TargetError

    load_config(args.config)  # fail here, with the reason, before any process starts
    if (args.out / STATE_FILE).exists() and not args.resume:
        print(f"pricemaker live: error: {args.out} holds a feed run ({STATE_FILE}); "
              "--resume continues it, or choose another --out", file=sys.stderr)
        return 2
    if args.resume and not (args.out / STATE_FILE).exists():
        print(f"pricemaker live: error: --resume, but {args.out} holds no feed run",
              file=sys.stderr)
        return 2
    if not args.resume:
        (args.out / "trainer.ckpt").unlink(missing_ok=True)  # a new run learns afresh
    feed_args = ["--every", str(args.every)]
    for flag in ("region", "report", "backfill", "max_intervals", "poll_s", "forecast_source"):
        value = getattr(args, flag)
        if value is not None:
            feed_args += [f"--{flag.replace('_', '-')}", str(value)]
    service_args: list[str] = []
    for flag in ("clock", "gate_timeout_s", "speed"):
        value = getattr(args, flag)
        if value is not None:
            service_args += [f"--{flag.replace('_', '-')}", str(value)]
    terminate_on_sigterm()  # SIGTERM unwinds like Ctrl-C: every child is stopped
    viewer, view = None, None
    try:
        if args.rerun:
            try:
                target = RerunTarget.parse(args.rerun, args.out / "recording.rrd")
            except TargetError as exc:
                print(f"pricemaker live: error: {exc}", file=sys.stderr)
                return 2
            viewer, view = _one_viewer(target, tuple(target.words()), args.web_listen, "live")
        rc = live_loop(args.config, args.controller, args.source, args.out,
                       feed_args=feed_args, service_args=service_args,
                       verbose=args.verbose, view=view)
    except RunFailed as exc:
        print(f"pricemaker live: {exc}", file=sys.stderr)
        return 1
    except Terminated:
        print(f"pricemaker live: terminated; services stopped (`pricemaker live --resume "
              f"--out {args.out} ...` continues)", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"pricemaker live: interrupted; services stopped (`pricemaker live --resume "
              f"--out {args.out} ...` continues)", file=sys.stderr)
        return 130
    finally:
        if viewer is not None:
            viewer.stop(5.0)
    print(f"pricemaker live: the feed ended; {args.out.resolve()} holds intervals.csv and "
          "summary.json")
    return rc
