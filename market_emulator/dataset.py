"""The compact AEMO price-and-demand dataset the project ships, and its builder.

Built by ``pricemaker data build --source DIR`` from AEMO's daily PUBLIC_PRICES reports:
DREGION (5-minute dispatch) and TREGION (30-minute trading) rows of every region, the
newest version of each table in each report, ``INTERVENTION = 0`` rows only where that
column exists. One table, one row per (resolution, region, interval):

=================  ========  ==========================================================
column             unit      meaning
=================  ========  ==========================================================
interval_end       NEM time  end of the interval (AEMO SETTLEMENTDATE), UTC+10, no DST
region             --        NEM region id (NSW1, QLD1, SA1, TAS1, VIC1)
resolution_min     minutes   5 (DREGION, dispatch) or 30 (TREGION, trading interval)
demand_mw          MW        AEMO TOTALDEMAND of the region (empty in every row: a
                             dataset of prices alone, from AEMO's monthly tables)
rrp_aud_per_mwh    $/MWh     AEMO regional reference price (RRP)
=================  ========  ==========================================================

Values are copied as AEMO wrote them (no re-rounding). The file is gzip-compressed CSV
written deterministically (the same sources give the same bytes), beside a provenance
file naming every source file with its SHA-256.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from market_emulator.mms import MmsFormatError, read_reports
from foundation.price_limits import PriceLimits, nem_price_limits

__all__ = [
    "COLUMNS",
    "DatasetError",
    "PriceDataset",
    "PriceSeries",
    "REGIONS",
    "build_dataset",
    "dataset_path",
    "load_dataset",
    "predispatch_path",
    "read_table_file",
    "sha256_of",
    "shipped_dataset_path",
]

log = logging.getLogger(__name__)

COLUMNS = ("interval_end", "region", "resolution_min", "demand_mw", "rrp_aud_per_mwh")
REGIONS = ("NSW1", "QLD1", "SA1", "TAS1", "VIC1")
RESOLUTIONS_MIN = (5, 30)
DEMAND_RANGE_MW = (0.0, 50_000.0)
"""Plausible TOTALDEMAND of one NEM region; outside is a data error, not a market event."""

SHIPPED_NAME = "aemo_prices_2018.csv.gz"
PROVENANCE_SUFFIX = ".provenance.json"


class DatasetError(ValueError):
    """A dataset (or a source report) that fails validation, with where and why."""


def shipped_dataset_path(name: str | None = None) -> Path:
    """Where a dataset shipped with the package lives (default: the 2018 one; ``name``:
    another by its stem, e.g. ``aemo_prices_2021_01``)."""
    return Path(str(resources.files("market_emulator") / "data" /
                    (SHIPPED_NAME if name is None else f"{name}.csv.gz")))


def dataset_path(dataset: str | Path | None) -> Path:
    """``data.dataset`` as a file: None the shipped 2018 dataset; a bare name (no
    directory, no suffix) a shipped one of that stem; otherwise a path."""
    if dataset is None:
        return shipped_dataset_path()
    text = str(dataset)
    if "/" not in text and "." not in text:
        return shipped_dataset_path(text)
    return Path(text)


def predispatch_path(dataset: str | Path | None) -> Path:
    """The pre-dispatch table beside a dataset: ``<stem>_predispatch.csv.gz``."""
    path = dataset_path(dataset)
    return path.with_name(path.name.removesuffix(".csv.gz") + "_predispatch.csv.gz")


# --------------------------------------------------------------------------- build


@dataclass(frozen=True)
class _TableSpec:
    table: str
    resolution_min: int


_SPECS = (_TableSpec("DREGION", 5), _TableSpec("TREGION", 30))


def _mms_time_to_iso(value: str) -> str:
    # AEMO writes "2018/06/02 04:30:00"; the dataset uses ISO 8601 without zone (NEM time).
    return value.strip().replace("/", "-").replace(" ", "T")


def _rows_of_report(path: Path) -> tuple[list[tuple[str, str, int, str, str]], dict[str, int]]:
    rows: list[tuple[str, str, int, str, str]] = []
    versions: dict[str, int] = {}
    for report in read_reports(path):
        if report.problems:
            first = report.problems[0]
            raise DatasetError(
                f"{first.source} line {first.line}: {first.reason} "
                f"({len(report.problems)} problem(s) in this report)"
            )
        for spec in _SPECS:
            table = report.table(spec.table)  # newest version: columns by name below
            versions[spec.table] = table.version
            ends = table.column("SETTLEMENTDATE")
            regions = table.column("REGIONID")
            demand = table.column("TOTALDEMAND")
            rrp = table.column("RRP")
            keep: Iterable[bool]
            if table.has_column("INTERVENTION"):
                keep = (v.strip() == "0" for v in table.column("INTERVENTION"))
            else:
                keep = (True for _ in ends)
            for k, end, region, d, p in zip(keep, ends, regions, demand, rrp, strict=True):
                if k:
                    rows.append((_mms_time_to_iso(end), region.strip(), spec.resolution_min,
                                 d.strip(), p.strip()))
    return rows, versions


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def build_dataset(
    source: str | Path,
    out: str | Path | None = None,
    *,
    progress: Callable[[Iterable[Path]], Iterable[Path]] | None = None,
) -> dict:
    """Build the dataset from the PUBLIC_PRICES reports in ``source``.

    Writes ``out`` (default: the shipped path) and ``out`` + ``.provenance.json``;
    validates the result with :func:`load_dataset` before returning the provenance.
    """
    source = Path(source)
    out = Path(out) if out is not None else shipped_dataset_path()
    files = sorted(p for p in source.iterdir()
                   if p.name.upper().startswith("PUBLIC_PRICES_")
                   and p.suffix.lower() in (".zip", ".csv"))
    if not files:
        raise DatasetError(f"{source}: no PUBLIC_PRICES_*.zip or .csv report found")
    rows: list[tuple[str, str, int, str, str]] = []
    sources = []
    versions_seen: dict[str, set[int]] = {}
    for path in (progress(files) if progress else files):
        try:
            file_rows, versions = _rows_of_report(path)
        except (MmsFormatError, KeyError) as exc:
            raise DatasetError(f"{path.name}: {exc}") from exc
        rows.extend(file_rows)
        for table, version in versions.items():
            versions_seen.setdefault(table, set()).add(version)
        sources.append({"name": path.name, "bytes": path.stat().st_size, "sha256": sha256_of(path)})

    rows.sort(key=lambda r: (r[2], r[1], r[0]))
    text = io.StringIO()
    text.write(",".join(COLUMNS) + "\n")
    for end, region, res, demand, rrp in rows:
        text.write(f"{end},{region},{res},{demand},{rrp}\n")
    out.parent.mkdir(parents=True, exist_ok=True)
    # mtime=0 and no file name in the header: the same sources give the same bytes.
    with out.open("wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw,
                                               mtime=0, compresslevel=9) as gz:
        gz.write(text.getvalue().encode("ascii"))

    dataset = load_dataset(out, check_provenance=False)
    provenance = {
        "data": "AEMO",
        "description": (
            "Regional price (RRP) and demand (TOTALDEMAND) of the NEM, from AEMO's daily "
            "PUBLIC_PRICES reports: DREGION (5-minute dispatch) and TREGION (30-minute "
            "trading) tables, newest table version of each report, INTERVENTION = 0 rows "
            "only where that column exists."
        ),
        "licence": "AEMO copyright permissions notice (public MMS/NEMWEB data)",
        "timezone": "NEM time (UTC+10:00, no daylight saving); interval_end = AEMO SETTLEMENTDATE",
        "columns": {
            "interval_end": "end of the interval, NEM time",
            "region": "NEM region id",
            "resolution_min": "5 = DREGION dispatch interval, 30 = TREGION trading interval",
            "demand_mw": "TOTALDEMAND, MW",
            "rrp_aud_per_mwh": "RRP, $/MWh",
        },
        "table_versions_used": {k: sorted(v) for k, v in sorted(versions_seen.items())},
        "coverage": dataset.coverage(),
        "rows": int(len(dataset.frame)),
        "file": out.name,
        "file_sha256": sha256_of(out),
        "source_files": sources,
        "built_by": "pricemaker data build",
    }
    prov_path = out.with_name(out.name + PROVENANCE_SUFFIX)
    prov_path.write_text(json.dumps(provenance, indent=1) + "\n")
    log.info("wrote %s (%d rows) and %s", out, len(dataset.frame), prov_path.name)
    return provenance


# ---------------------------------------------------------------------------- load


@dataclass(frozen=True)
class PriceSeries:
    """One region at one resolution: contiguous intervals, in time order."""

    region: str
    resolution_min: int
    interval_end: np.ndarray
    """``datetime64[m]``, NEM time."""
    demand_mw: np.ndarray
    rrp_aud_per_mwh: np.ndarray

    def index_of(self, interval_end: np.datetime64) -> int:
        """Position of the interval ending at ``interval_end``; an error if absent."""
        t = np.datetime64(interval_end, "m")
        i = int(np.searchsorted(self.interval_end, t))
        if i >= len(self.interval_end) or self.interval_end[i] != t:
            raise DatasetError(
                f"{self.region} {self.resolution_min}-min data has no interval ending {t} "
                f"(covers {self.interval_end[0]} to {self.interval_end[-1]})"
            )
        return i


@dataclass(frozen=True)
class PriceDataset:
    """The validated dataset: a table with the columns of the module docstring."""

    frame: pd.DataFrame
    path: Path

    @property
    def has_demand(self) -> bool:
        """False for a dataset of prices alone (every ``demand_mw`` empty)."""
        return not bool(self.frame["demand_mw"].isna().all())

    def series(self, region: str, resolution_min: int) -> PriceSeries:
        sel = self.frame[(self.frame["region"] == region)
                         & (self.frame["resolution_min"] == resolution_min)]
        if sel.empty:
            have = sorted({(r, int(m)) for r, m in
                           zip(self.frame["region"], self.frame["resolution_min"], strict=True)})
            raise DatasetError(f"{self.path.name}: no {region} data at {resolution_min} min "
                               f"(has {have})")
        return PriceSeries(
            region=region,
            resolution_min=resolution_min,
            interval_end=sel["interval_end"].to_numpy().astype("datetime64[m]"),
            demand_mw=sel["demand_mw"].to_numpy(dtype=float),
            rrp_aud_per_mwh=sel["rrp_aud_per_mwh"].to_numpy(dtype=float),
        )

    def coverage(self) -> dict[str, dict[str, object]]:
        """First and last interval and count, per ``REGION/RESOLUTION``."""
        out: dict[str, dict[str, object]] = {}
        for (res, region), g in self.frame.groupby(["resolution_min", "region"], sort=True):
            out[f"{region}/{int(res)}min"] = {
                "first_interval_end": str(g["interval_end"].iloc[0]).replace(" ", "T"),
                "last_interval_end": str(g["interval_end"].iloc[-1]).replace(" ", "T"),
                "intervals": int(len(g)),
            }
        return out


def read_table_file(path: Path, columns: tuple[str, ...], error: type[Exception], *,
                    check_provenance: bool = True) -> pd.DataFrame:
    """A shipped table (gzip CSV, every cell as text) with exactly ``columns``; with
    ``check_provenance`` its SHA-256 must be the one its provenance file records.
    ``error`` (the caller's exception type) says what is wrong, naming the file."""
    if check_provenance:
        prov = path.with_name(path.name + PROVENANCE_SUFFIX)
        if not prov.exists():
            raise error(f"{path.name}: provenance file {prov.name} is missing")
        recorded = json.loads(prov.read_text()).get("file_sha256")
        actual = sha256_of(path)
        if recorded != actual:
            raise error(f"{path.name}: SHA-256 {actual} does not match its provenance "
                        f"({recorded}): the file was changed after it was built")
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (OSError, EOFError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise error(f"{path.name}: unreadable ({exc})") from exc
    if tuple(frame.columns) != columns:
        raise error(f"{path.name}: columns {list(frame.columns)}, expected {list(columns)}")
    return frame


def _fail(path: Path, line: int, what: str) -> None:
    raise DatasetError(f"{path.name} line {line}: {what}")


def load_dataset(
    path: str | Path | None = None,
    *,
    limits: PriceLimits | None = None,
    check_provenance: bool = True,
) -> PriceDataset:
    """Load and validate a dataset (default: the shipped one).

    Rejects, with the file line and the reason: missing or extra columns, unparsable
    values, unknown regions or resolutions, duplicated intervals, gaps, demand outside
    ``DEMAND_RANGE_MW`` and prices outside the floor and cap in force on that date. With
    ``check_provenance`` the file's SHA-256 must match its provenance file.
    """
    path = dataset_path(path)
    if not path.exists():
        raise DatasetError(f"{path}: dataset not found (build it with `pricemaker data build`)")
    frame = read_table_file(path, COLUMNS, DatasetError, check_provenance=check_provenance)
    line = np.arange(len(frame)) + 2  # file line of each row (line 1 is the header)

    ends = pd.to_datetime(frame["interval_end"], format="%Y-%m-%dT%H:%M:%S", errors="coerce")
    # A dataset of prices alone (AEMO's monthly DISPATCHPRICE has no demand) leaves
    # demand_mw empty in every row: NaN, a dataset without demand (PriceDataset.has_demand).
    no_demand = bool((frame["demand_mw"] == "").all()) and len(frame) > 0
    for name, values in (("demand_mw", frame["demand_mw"]),
                         ("rrp_aud_per_mwh", frame["rrp_aud_per_mwh"])):
        parsed = pd.to_numeric(values, errors="coerce")
        if name == "demand_mw" and no_demand:
            frame[name] = parsed.astype(float)
            continue
        bad = np.flatnonzero(~np.isfinite(parsed.to_numpy(dtype=float)))
        if bad.size:
            _fail(path, line[bad[0]], f"{name} = {values.iloc[bad[0]]!r} is not a finite number")
        frame[name] = parsed.astype(float)
    bad = np.flatnonzero(ends.isna().to_numpy())
    if bad.size:
        _fail(path, line[bad[0]], f"interval_end = {frame['interval_end'].iloc[bad[0]]!r} is not "
                                  "an ISO time YYYY-MM-DDTHH:MM:SS")
    frame["interval_end"] = ends
    res = pd.to_numeric(frame["resolution_min"], errors="coerce")
    bad = np.flatnonzero(~res.isin(RESOLUTIONS_MIN).to_numpy())
    if bad.size:
        _fail(path, line[bad[0]], f"resolution_min = {frame['resolution_min'].iloc[bad[0]]!r}, "
                                  f"expected one of {RESOLUTIONS_MIN}")
    frame["resolution_min"] = res.astype(int)
    bad = np.flatnonzero(~frame["region"].isin(REGIONS).to_numpy())
    if bad.size:
        _fail(path, line[bad[0]], f"region = {frame['region'].iloc[bad[0]]!r}, "
                                  f"expected one of {REGIONS}")

    demand = frame["demand_mw"].to_numpy()
    bad = np.flatnonzero(((demand < DEMAND_RANGE_MW[0]) | (demand > DEMAND_RANGE_MW[1]))
                         & ~np.isnan(demand))
    if bad.size:
        i = bad[0]
        _fail(path, line[i], f"demand_mw = {demand[i]} outside the plausible range "
                             f"{DEMAND_RANGE_MW} MW ({frame['region'].iloc[i]}, "
                             f"{frame['interval_end'].iloc[i]})")
    limits = limits or nem_price_limits()
    starts = (frame["interval_end"].to_numpy().astype("datetime64[m]")
              - frame["resolution_min"].to_numpy().astype("timedelta64[m]"))
    cap = limits.cap_for(starts)
    floor = limits.floor_for(starts)
    rrp = frame["rrp_aud_per_mwh"].to_numpy()
    bad = np.flatnonzero((rrp > cap) | (rrp < floor))
    if bad.size:
        i = bad[0]
        _fail(path, line[i], f"rrp_aud_per_mwh = {rrp[i]} outside [{floor[i]}, {cap[i]}], the "
                             f"floor and cap in force for the interval ending "
                             f"{frame['interval_end'].iloc[i]} ({frame['region'].iloc[i]})")

    frame["_line"] = line
    frame = frame.sort_values(["resolution_min", "region", "interval_end"], kind="stable")
    for (res_min, region), g in frame.groupby(["resolution_min", "region"], sort=False):
        t = g["interval_end"].to_numpy().astype("datetime64[m]")
        step = np.diff(t)
        expected = np.timedelta64(int(res_min), "m")
        dup = np.flatnonzero(step == np.timedelta64(0, "m"))
        if dup.size:
            j = dup[0]
            raise DatasetError(
                f"{path.name}: duplicate interval {region} {res_min}-min ending {t[j]} "
                f"(lines {g['_line'].iloc[j]} and {g['_line'].iloc[j + 1]})"
            )
        gap = np.flatnonzero(step != expected)
        if gap.size:
            j = gap[0]
            missing = int(step[j] // expected) - 1
            raise DatasetError(
                f"{path.name}: gap in {region} {res_min}-min data: no interval between "
                f"{t[j]} and {t[j + 1]} ({missing} missing; lines {g['_line'].iloc[j]} "
                f"and {g['_line'].iloc[j + 1]})"
            )
    frame = frame.drop(columns="_line").reset_index(drop=True)
    return PriceDataset(frame=frame, path=path)
