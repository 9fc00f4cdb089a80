"""``pricemaker simulate``: one scenario and one controller in one process."""

from __future__ import annotations

import argparse
from pathlib import Path

from bidder.registry import CONTROLLERS, controllers_help
from pricemaker.cli.common import add_every_arg, non_negative_int, trader_printer


def register(sub) -> None:
    sim = sub.add_parser("simulate", help="run a scenario in one process",
                         epilog=controllers_help(),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    sim.add_argument("--config", required=True, type=Path)
    sim.add_argument("--controller", required=True, choices=CONTROLLERS)
    sim.add_argument("--out", required=True, type=Path, help="output directory")
    sim.add_argument("--accounting", choices=("corrected", "faithful"), default=None,
                     help="override the config's accounting")
    sim.add_argument("--seed", type=non_negative_int, default=None, help="override the config's seed")
    sim.add_argument("--no-figures", action="store_true")
    sim.add_argument("--no-progress", action="store_true")
    sim.set_defaults(func=simulate_command)

    rep = sub.add_parser("replay", help="a controller on archived AEMO reports in one "
                                        "process, settled in shadow as the feed settles it")
    rep.add_argument("--config", required=True, type=Path)
    rep.add_argument("--source", required=True, type=Path,
                     help="a directory of archived reports (as `pricemaker feed --source`)")
    rep.add_argument("--controllers", "--controller", nargs="+", required=True,
                     choices=CONTROLLERS, metavar="CONTROLLER",
                     help="one or more; with several, each into OUT/<controller>/ and a "
                          "table of them all")
    rep.add_argument("--forecast-source", type=Path, default=None,
                     help="feed.forecast: predispatch: a directory of PUBLIC_PREDISPATCHIS "
                          "reports (default: --source)")
    rep.add_argument("--out", required=True, type=Path,
                     help="intervals.csv (the feed's columns) and summary.json")
    rep.add_argument("--region", default=None, help="NEM region (default: the config's)")
    rep.add_argument("--max-intervals", type=non_negative_int, default=None)
    rep.add_argument("--impact", type=float, default=None, metavar="AUD_PER_MWH_PER_MW",
                     help="override feed.impact_aud_per_mwh_per_mw (the shadow settlement's "
                          "estimated price impact; 0: price-taker)")
    add_every_arg(rep)
    rep.set_defaults(func=replay_command)


def simulate_command(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from foundation.config import load_config
    from pricemaker.report import summary_table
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
    print(summary_table(result.summary))
    print(f"intervals.csv, summary.json and figures/ in {Path(args.out).resolve()}")
    return 0


def replay_command(args: argparse.Namespace) -> int:
    import json
    import sys

    from foundation.config import load_config
    from pricemaker.replay import FeedControllerError, check_feed_controller, replay

    import msgspec

    config = load_config(args.config)
    if args.impact is not None:
        if not args.impact >= 0:
            print("pricemaker replay: error: --impact must be >= 0", file=sys.stderr)
            return 2
        config = msgspec.structs.replace(config, feed=msgspec.structs.replace(
            config.feed, impact_aud_per_mwh_per_mw=args.impact))
    if not args.source.is_dir():
        print(f"pricemaker replay: error: {args.source} is not a directory", file=sys.stderr)
        return 2
    try:
        for name in args.controllers:
            check_feed_controller(name)
    except FeedControllerError as exc:
        print(f"pricemaker replay: error: {exc}", file=sys.stderr)
        return 2
    several = len(args.controllers) > 1
    table = []
    for name in args.controllers:
        out = args.out / name if several else args.out
        got = replay(config, args.source, name, region=args.region,
                     max_intervals=args.max_intervals, out=out,
                     forecast_source=args.forecast_source,
                     on_interval=None if several else trader_printer(args.every))
        (out / "summary.json").write_text(json.dumps(got.summary, indent=2) + "\n")
        s = got.summary
        print(f"replay {s['region']} with {name}: {s['intervals']} intervals settled in "
              f"SHADOW (+{s['observed_only_intervals']} observed only), shadow revenue "
              f"{s['shadow_revenue_aud']:.2f} $ ({s['shadow_revenue_per_day_aud']:.2f} $/day), "
              f"{s['gaps']} gaps; intervals.csv and summary.json in {out.resolve()}",
              flush=True)
        table.append(s)
    if several:
        mpc = next((s["shadow_revenue_aud"] for s in table if s["controller"] == "mpc"), None)
        print(f"\n| controller | shadow revenue, AUD | AUD/day |{' x mpc |' if mpc else ''}"
              f" worst day, AUD | uncleared warnings |")
        print(f"|---|---|---|{'---|' if mpc else ''}---|---|")
        for s in table:
            ratio = f" {s['shadow_revenue_aud'] / mpc:.2f} |" if mpc else ""
            print(f"| {s['controller']} | {s['shadow_revenue_aud']:,.0f} | "
                  f"{s['shadow_revenue_per_day_aud']:,.0f} |{ratio} "
                  f"{s['risk'].get('worst_day_aud', 0.0):,.0f} | "
                  f"{s['uncleared']['warnings']} |")
    return 0
