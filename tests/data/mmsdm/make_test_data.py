"""Writes this folder's test files from AEMO's real rows (run once; kept for provenance).

    python tests/data/mmsdm/make_test_data.py ../shared/data/aemo/predispatch_2021_01

From the NEMOSIS parquet of January 2021 (SOURCES.md beside this script): SA1's
DISPATCHPRICE for 2021-01-08 00:05 to 02:00 (24 five-minute intervals) and its
PREDISPATCHPRICE runs ending 2021-01-08 00:00, 00:30 and 01:00, each written twice: as a
parquet of the same columns (NEMOSIS's layout) and as a zipped MMS CSV (AEMO's layout:
C header, I row, D rows, the END OF REPORT footer), values as AEMO publishes them.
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


def _mms(table: str, version: int, frame: pd.DataFrame) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["C", "NEMP.WORLD", f"PUBLIC_DVD_{table}", "AEMO", "PUBLIC", "2021/02/08",
                "00:00:00", "0000000300000000", f"PUBLIC_DVD_{table}", "0000000300000000"])
    name, sub = {"DISPATCHPRICE": ("DISPATCH", "PRICE"),
                 "PREDISPATCHPRICE": ("PREDISPATCH", "REGION_PRICES")}[table]
    w.writerow(["I", name, sub, str(version), *frame.columns])
    cols = []
    for c in frame.columns:
        v = frame[c]
        if pd.api.types.is_datetime64_any_dtype(v):
            cols.append([f'"{x.strftime("%Y/%m/%d %H:%M:%S")}"' for x in v])
        elif pd.api.types.is_float_dtype(v):
            # float32 (NEMOSIS) as its shortest decimal, as AEMO published it
            cols.append(["" if np.isnan(x) else np.format_float_positional(
                x, unique=True, trim="-") for x in v.to_numpy()])
        else:
            cols.append([str(x) for x in v])
    for cells in zip(*cols, strict=True):
        out.write(",".join(["D", name, sub, str(version), *cells]) + "\n")
    lines = out.getvalue().count("\n") + 1
    out.write(f'C,"END OF REPORT",{lines}\n')
    return out.getvalue()


def main(src: Path) -> None:
    d = pd.read_parquet(src / "PUBLIC_DVD_DISPATCHPRICE_202101010000.parquet")
    d = d[(d["REGIONID"] == "SA1") & (d["SETTLEMENTDATE"] > "2021/01/08 00:00:00")
          & (d["SETTLEMENTDATE"] <= "2021/01/08 02:00:00")].reset_index(drop=True)
    p = pd.read_parquet(src / "PUBLIC_DVD_PREDISPATCHPRICE_202101010000.parquet")
    runs = pd.to_datetime(["2021-01-08 00:00", "2021-01-08 00:30", "2021-01-08 01:00"])
    p = p[(p["REGIONID"] == "SA1") & p["PREDISPATCH_RUN_DATETIME"].isin(runs)]
    p = p.reset_index(drop=True)
    p["REGIONID"] = p["REGIONID"].astype(str)
    for table, frame, version in (("DISPATCHPRICE", d, 4), ("PREDISPATCHPRICE", p, 5)):
        stem = f"PUBLIC_DVD_{table}_202101010000"
        frame.to_parquet(HERE / f"{stem}.parquet", index=False)
        with zipfile.ZipFile(HERE / f"{stem}.zip", "w", zipfile.ZIP_DEFLATED) as z:
            info = zipfile.ZipInfo(f"{stem}.CSV", date_time=(2021, 2, 8, 0, 0, 0))
            z.writestr(info, _mms(table, version, frame))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
