"""``pricemaker data build``: the compact dataset from AEMO's PUBLIC_PRICES reports;
``pricemaker data monthly``: a month's prices and pre-dispatch forecasts from AEMO's
monthly MMSDM tables."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:
    data = sub.add_parser("data", help="the AEMO dataset")
    data_sub = data.add_subparsers(dest="data_command", required=True)
    build = data_sub.add_parser("build", help="build the compact dataset from PUBLIC_PRICES reports")
    build.add_argument("--source", required=True, type=Path,
                       help="directory of PUBLIC_PRICES_*.zip (or .CSV) reports")
    build.add_argument("--out", type=Path, default=None,
                       help="output file (default: the dataset shipped in the package)")
    build.set_defaults(func=build_command)
    monthly = data_sub.add_parser(
        "monthly", help="a month's prices and pre-dispatch forecasts from AEMO's monthly "
                        "DISPATCHPRICE and PREDISPATCHPRICE tables (NEMOSIS parquet or AEMO's "
                        "zipped MMS CSV)")
    monthly.add_argument("--dispatch", required=True, type=Path,
                         help="PUBLIC_DVD_DISPATCHPRICE_<yyyymm>010000.parquet or .zip")
    monthly.add_argument("--predispatch", required=True, type=Path,
                         help="PUBLIC_DVD_PREDISPATCHPRICE_<yyyymm>010000.parquet or .zip")
    monthly.add_argument("--stem", required=True,
                         help="output name, e.g. aemo_prices_2021_01 (and <stem>_predispatch)")
    monthly.add_argument("--out", type=Path, default=None,
                         help="output directory (default: the package's data directory)")
    monthly.set_defaults(func=monthly_command)


def build_command(args: argparse.Namespace) -> int:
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


def monthly_command(args: argparse.Namespace) -> int:
    from market_emulator.dataset import shipped_dataset_path
    from market_emulator.monthly import build_monthly

    out = args.out or shipped_dataset_path().parent
    for name, prov in build_monthly(args.dispatch, args.predispatch, out,
                                    stem=args.stem).items():
        print(f"wrote {out / name}: {prov['rows']} rows (sha256 {prov['file_sha256'][:16]}...)")
    return 0
