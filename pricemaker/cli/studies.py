"""The studies beyond one run: ``sweep`` (battery sizes x regions x forecasts),
``heldout`` (learn, freeze, evaluate on months not seen), ``decompose`` (from the secant
MPC to the oracle, one change at a time), ``players`` (the other players against AEMO's
prices), ``forecasts`` (each forecast's error) and ``impact`` (the battery's price impact
on the history-anchored market). Each ends with its table on the terminal and says where
its files are."""

from __future__ import annotations

import argparse
import sys
from datetime import datetime
from pathlib import Path

from bidder.registry import CONTROLLERS
from pricemaker.cli.common import config_setting, positive_float, positive_int

REGIONS = ("NSW1", "QLD1", "SA1", "TAS1", "VIC1")
MAINLAND = ("NSW1", "QLD1", "SA1", "VIC1")


def register(sub) -> None:
    from market_emulator.forecast import FORECASTERS
    from pricemaker.heldout import LEARNING, REFERENCE

    forecasts = ("no_battery_clearing_price", *FORECASTERS, "predispatch",
                 "predispatch_corrected")

    ho = sub.add_parser("heldout", help="learn on the first months, freeze, evaluate on the rest")
    ho.add_argument("--config", required=True, type=Path)
    ho.add_argument("--split", type=datetime.fromisoformat,
                    default=datetime(2018, 8, 1), help="end of the training span (NEM time)")
    ho.add_argument("--controllers", nargs="+", default=list(LEARNING + REFERENCE),
                    choices=CONTROLLERS)
    ho.add_argument("--seeds", type=positive_int, default=3, help="seeds per learned controller")
    ho.add_argument("--workers", type=positive_int, default=None, help="processes (default: cores)")
    _executor_args(ho)
    ho.add_argument("--out", required=True, type=Path)
    ho.set_defaults(func=heldout_command)

    sw = sub.add_parser("sweep", help="market-power sweep: battery sizes x regions")
    sw.add_argument("--config", required=True, type=Path)
    sw.add_argument("--regions", nargs="+", default=["SA1"], choices=REGIONS)
    sw.add_argument("--power-mw", nargs="+", type=positive_float, default=[50, 100, 300, 600])
    sw.add_argument("--duration-h", nargs="+", type=positive_float, default=[1.0, 3.43],
                    help="hours of energy at full power (the paper's battery: 3.43)")
    sw.add_argument("--controllers", nargs="+", choices=CONTROLLERS,
                    default=["mpc", "mpc_pm_known", "mpc_pm_learned", "mpc_dp_learned"])
    sw.add_argument("--seeds", type=positive_int, default=1,
                    help="runs of each policy learner (seed, seed+1, ...)")
    sw.add_argument("--forecasts", "--forecast", nargs="+", default=None,
                    choices=forecasts,
                    help="mpc.forecast at every point (default: the config's; predispatch "
                         "where the dataset has AEMO's: configs/history-2021-01.yaml)")
    sw.add_argument("--bids", nargs="+", default=None, choices=("pair", "curve", "supply", "bands"),
                    help="bid forms at every point (mpc.bids; supply: the curve as a "
                         "price-maker's supply function); a controller runs under the "
                         "forms it makes (default: the config's)")
    sw.add_argument("--uncertainty", nargs="+", default=None,
                    choices=("none", "error_scenarios"),
                    help="mpc.uncertainty at every point (error_scenarios: the exact MPCs "
                         "plan on the forecast's past errors; needs mpc.response: anchored)")
    sw.add_argument("--set", dest="settings", action="append", type=config_setting,
                    metavar="SECTION.FIELD=VALUE",
                    help="a config field changed at every point, for example "
                         "mpc.curve_purchase_limit=0.1 (repeatable; checked like the file)")
    sw.add_argument("--workers", type=positive_int, default=None, help="processes (default: cores)")
    _executor_args(sw)
    sw.add_argument("--out", required=True, type=Path)
    sw.set_defaults(func=sweep_command)

    de = sub.add_parser("decompose", help="from the secant MPC to the oracle, one change at "
                                          "a time")
    de.add_argument("--config", required=True, type=Path)
    de.add_argument("--seeds", type=positive_int, default=3, help="runs of the policy learner")
    de.add_argument("--workers", type=positive_int, default=None, help="processes (default: cores)")
    de.add_argument("--out", required=True, type=Path)
    de.set_defaults(func=decompose_command)

    pl = sub.add_parser("players", help="the other players' prices against AEMO's real RRP")
    pl.add_argument("--config", type=Path, default=Path("configs/paper.yaml"),
                    help="the fixed-offer scenario (its span is used)")
    pl.add_argument("--fleet-config", type=Path, default=Path("configs/fleet.yaml"))
    pl.add_argument("--regions", nargs="+", default=list(REGIONS))
    pl.add_argument("--out", required=True, type=Path)
    pl.set_defaults(func=players_command)

    fc = sub.add_parser("forecasts", help="each forecast's error against what happened")
    fc.add_argument("--config", type=Path, default=Path("configs/history.yaml"))
    fc.add_argument("--regions", nargs="+", default=list(MAINLAND), choices=REGIONS)
    fc.add_argument("--forecasts", nargs="+", default=list(FORECASTERS),
                    choices=forecasts,
                    help="predispatch: AEMO's own, where the dataset has it "
                         "(configs/history-2021-01.yaml)")
    fc.add_argument("--out", required=True, type=Path)
    fc.set_defaults(func=forecasts_command)

    im = sub.add_parser("impact", help="the battery's price impact against its MW, per region")
    im.add_argument("--config", type=Path, default=Path("configs/history.yaml"))
    im.add_argument("--regions", nargs="+", default=list(MAINLAND), choices=REGIONS)
    im.add_argument("--power-mw", nargs="+", type=positive_float,
                    default=[-300, -200, -100, -50, 0, 50, 100, 200, 300])
    im.add_argument("--out", required=True, type=Path)
    im.set_defaults(func=impact_command)


def _executor_args(p) -> None:
    from pricemaker.executor import EXECUTORS

    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where the tasks run: local (a pool of processes here) or ray")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="join the Ray cluster at ADDR (host:port; default: a local Ray "
                        "started for this command)")


def _executor(args: argparse.Namespace):
    from pricemaker.executor import make_executor

    return make_executor(args.executor, workers=args.workers, ray_address=args.ray_address)


def _progress(done: int, total: int, label: str, failure) -> None:
    what = f"FAILED: {failure.error}" if failure is not None else "done"
    print(f"[{done}/{total}] {label}: {what}", file=sys.stderr, flush=True)


def _run_tasks(args: argparse.Namespace, command, *pos, **kwargs) -> tuple[object, bool]:
    """A batch command on the executor ``args`` name: its result and whether tasks
    failed (each named, one line; the result is then the other tasks')."""
    from pricemaker.executor import TasksFailed

    try:
        return command(*pos, executor=_executor(args), progress=_progress, **kwargs), False
    except TasksFailed as exc:
        for f in exc.failures:
            print(f"pricemaker: task {f.label} failed: {f.error}", file=sys.stderr)
        return exc.results, True


def heldout_command(args: argparse.Namespace) -> int:
    from foundation.config import load_config
    from pricemaker.heldout import heldout

    config = load_config(args.config)
    _, failed = _run_tasks(args, heldout, config, args.split, args.out,
                           controllers=tuple(args.controllers), seeds=args.seeds,
                           workers=args.workers)
    if failed:
        print("pricemaker heldout: nothing written: every figure compares the runs",
              file=sys.stderr)
        return 1
    print((args.out / "heldout.md").read_text())
    print(f"heldout.json and heldout.md in {args.out.resolve()}")
    return 0


def sweep_command(args: argparse.Namespace) -> int:
    from foundation.config import load_config
    from pricemaker.cli.common import settings_overrides
    from pricemaker.sweep import sweep, sweep_table

    config = load_config(args.config, **settings_overrides(args.settings))
    rows, failed = _run_tasks(args, sweep, config, args.out, regions=tuple(args.regions),
                              powers_mw=tuple(args.power_mw),
                              durations_h=tuple(args.duration_h),
                              controllers=tuple(args.controllers), workers=args.workers,
                              seeds=args.seeds,
                              forecasts=tuple(args.forecasts) if args.forecasts else None,
                              bids=tuple(args.bids) if args.bids else None,
                              uncertainty=(tuple(args.uncertainty) if args.uncertainty
                                           else None))
    if rows:
        print(sweep_table(rows))
    print(f"sweep.csv and sweep-<region>.png in {args.out.resolve()}"
          f"{' (without the failed points)' if failed else ''}")
    return 1 if failed else 0


def decompose_command(args: argparse.Namespace) -> int:
    from foundation.config import load_config
    from pricemaker.decompose import decompose

    decompose(load_config(args.config), args.out, seeds=args.seeds, workers=args.workers)
    print((args.out / "decomposition.md").read_text())
    print(f"decomposition.csv, oracle_gap.csv and figures/ in {args.out.resolve()}")
    return 0


def players_command(args: argparse.Namespace) -> int:
    from foundation.config import load_config
    from pricemaker.players import players_report

    players_report(load_config(args.config), load_config(args.fleet_config), args.out,
                   tuple(args.regions))
    print((args.out / "players.md").read_text())
    return 0


def forecasts_command(args: argparse.Namespace) -> int:
    from foundation.config import load_config
    from pricemaker.uncertainty import forecast_errors, write_forecast_report

    config = load_config(args.config)
    rows = forecast_errors(config, tuple(args.regions), tuple(args.forecasts))
    print(write_forecast_report(config, rows, args.out))
    print(f"forecasts.csv and forecasts.md in {args.out.resolve()}")
    return 0


def impact_command(args: argparse.Namespace) -> int:
    from foundation.config import load_config
    from pricemaker.uncertainty import price_impact, write_impact_report

    config = load_config(args.config)
    rows = price_impact(config, tuple(args.regions), tuple(args.power_mw))
    print(write_impact_report(config, rows, args.out))
    print(f"impact.csv, impact.md and impact.png in {args.out.resolve()}")
    return 0
