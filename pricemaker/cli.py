"""The ``pricemaker`` command line.

    pricemaker data build --source DIR [--out FILE]
    pricemaker simulate --config FILE --controller mpc --out DIR [--accounting faithful]
"""

from __future__ import annotations

import argparse
import json
import logging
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

    overrides = {"accounting": args.accounting} if args.accounting else {}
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


def _parser() -> argparse.ArgumentParser:
    from pricemaker.simulate import CONTROLLERS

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
    sim.add_argument("--no-figures", action="store_true")
    sim.add_argument("--no-progress", action="store_true")
    sim.set_defaults(func=_simulate)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from market_emulator.dataset import DatasetError
    from pricemaker.config import ConfigError

    try:
        return int(args.func(args))
    except (ConfigError, DatasetError) as exc:
        print(f"pricemaker: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
