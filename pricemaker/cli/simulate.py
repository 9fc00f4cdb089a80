"""``pricemaker simulate``: one scenario and one controller in one process."""

from __future__ import annotations

import argparse
from pathlib import Path

from bidder.registry import CONTROLLERS, controllers_help
from pricemaker.cli.common import non_negative_int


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
