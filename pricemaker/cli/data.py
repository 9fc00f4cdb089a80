"""``pricemaker data build``: the compact dataset from AEMO's PUBLIC_PRICES reports."""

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
