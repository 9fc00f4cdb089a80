"""Writes this folder's test files from AEMO's real rows (run once; kept for provenance).

    python tests/data/predispatch_reports/make_test_data.py ../shared/data/aemo/predispatch_2021_01

From the NEMOSIS parquet of January 2021 (SOURCES.md beside this script), in AEMO's MMS
CSV report layout (C header, I row, D rows, the END OF REPORT footer), one zip per file:

- ``PUBLIC_PREDISPATCHIS_<run>_<published>.zip``: every pre-dispatch run whose first
  period ends 2021-01-08 00:00 to 12:00 (25 runs), every region, as the report's
  PREDISPATCH,REGION_PRICES: PREDISPATCHPRICE's rows and columns without
  PREDISPATCH_RUN_DATETIME (the report has only PREDISPATCHSEQNO);
- ``PUBLIC_TRADINGIS_<interval>_<n>.zip``: the 30-minute trading price of each region for
  the half-hours ending 2021-01-08 00:00 to 12:00 (25 files), TRADING,PRICE with
  SETTLEMENTDATE, RUNNO, REGIONID, PERIODID, RRP: the mean of the half-hour's six
  DISPATCHPRICE RRPs (INTERVENTION = 0), the trading price under 30-minute settlement.
"""

from __future__ import annotations

import csv
import io
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from market_emulator.monthly import dispatch_prices, read_table, trading_prices  # noqa: E402


def _column(v: pd.Series) -> list[str]:
    """One column's cells as AEMO writes them: times quoted, numbers as their shortest
    decimal (a NEMOSIS float32 as the float32's, not its float64 widening), empty for
    none."""
    if pd.api.types.is_datetime64_any_dtype(v):
        return [f'"{x.strftime("%Y/%m/%d %H:%M:%S")}"' for x in v]
    if pd.api.types.is_float_dtype(v):
        return ["" if np.isnan(x) else np.format_float_positional(x, unique=True, trim="-")
                for x in v.to_numpy()]
    return [str(x) for x in v]


def _report(kind: str, name: str, sub: str, version: int, frame: pd.DataFrame,
            stamp: str) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["C", "NEMP.WORLD", kind, "AEMO", "PUBLIC", stamp[:10], stamp[11:],
                "0000000300000000", kind, "0000000300000000"])
    w.writerow(["I", name, sub, str(version), *frame.columns])
    for cells in zip(*(_column(frame[c]) for c in frame.columns), strict=True):
        out.write(",".join(["D", name, sub, str(version), *cells]) + "\n")
    lines = out.getvalue().count("\n") + 1
    out.write(f'C,"END OF REPORT",{lines}\n')
    return out.getvalue()


def _write(stem: str, text: str, when: pd.Timestamp) -> None:
    with zipfile.ZipFile(HERE / f"{stem}.zip", "w", zipfile.ZIP_DEFLATED) as z:
        info = zipfile.ZipInfo(f"{stem}.CSV", date_time=when.timetuple()[:6])
        info.compress_type = zipfile.ZIP_DEFLATED
        z.writestr(info, text)


def main(src: Path) -> None:
    first, last = pd.Timestamp("2021-01-08 00:00"), pd.Timestamp("2021-01-08 12:00")
    p = pd.read_parquet(src / "PUBLIC_DVD_PREDISPATCHPRICE_202101010000.parquet")
    p = p[(p["PREDISPATCH_RUN_DATETIME"] >= first) & (p["PREDISPATCH_RUN_DATETIME"] <= last)]
    for run_end, g in p.groupby("PREDISPATCH_RUN_DATETIME", sort=True):
        g = g.drop(columns=["PREDISPATCH_RUN_DATETIME"]).sort_values(["REGIONID", "DATETIME"])
        g["REGIONID"] = g["REGIONID"].astype(str)
        g["PERIODID"] = g["PERIODID"].map(lambda n: f"{int(n):02d}")
        published = g["LASTCHANGED"].iloc[0]
        stem = (f"PUBLIC_PREDISPATCHIS_{run_end:%Y%m%d%H%M}_{published:%Y%m%d%H%M%S}")
        _write(stem, _report("PREDISPATCHIS", "PREDISPATCH", "REGION_PRICES", 1, g,
                             published.strftime("%Y/%m/%d %H:%M:%S")), published)
    five = dispatch_prices(read_table(src / "PUBLIC_DVD_DISPATCHPRICE_202101010000.parquet",
                                      "DISPATCHPRICE"))
    half = trading_prices(five)
    ends = pd.to_datetime(half["interval_end"])
    half = half[(ends >= first) & (ends <= last)]
    for n, (end, g) in enumerate(half.groupby("interval_end", sort=True)):
        end = pd.Timestamp(end)
        start = end - pd.Timedelta(minutes=30)
        day_start = (start - pd.Timedelta(hours=4)).normalize() + pd.Timedelta(hours=4)
        period = int((end - day_start) / pd.Timedelta(minutes=30))  # 1 ends at 04:30
        frame = pd.DataFrame({"SETTLEMENTDATE": [end] * len(g), "RUNNO": 1,
                              "REGIONID": g["region"].to_numpy(), "PERIODID": period,
                              "RRP": [float(x) for x in g["rrp_aud_per_mwh"]]})
        published = end + pd.Timedelta(seconds=20)
        _write(f"PUBLIC_TRADINGIS_{end:%Y%m%d%H%M}_{n:016d}",
               _report("TRADINGIS", "TRADING", "PRICE", 2, frame,
                       published.strftime("%Y/%m/%d %H:%M:%S")), published)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
