"""AEMO's monthly MMSDM tables as data: realised prices and pre-dispatch forecasts.

AEMO's archive (``MMSDM_<year>_<month>/.../PUBLIC_DVD_<TABLE>_<yyyymm>010000.zip``) holds
each table of a month as one zipped MMS CSV file; NEMOSIS, the field's downloader, caches
the same table as parquet of the same name (``PUBLIC_DVD_<TABLE>_<yyyymm>010000.parquet``,
AEMO's column names). :func:`read_table` reads either, with its provenance (file name,
bytes, SHA-256, format, the table version where the file says it): nothing of NEMOSIS is
needed to read what it wrote (pandas reads its parquet; :mod:`market_emulator.mms` AEMO's
CSV), and NEMOSIS itself would only add its downloader, which this machine cannot use.

Two tables are used:

=====================  ====================================================================
table                  what
=====================  ====================================================================
DISPATCHPRICE          the realised five-minute RRP per region (SETTLEMENTDATE = interval
                       end), ``INTERVENTION = 0``; under 30-minute settlement (to
                       2021-09-30) the trading price is the mean of the six five-minute RRPs
PREDISPATCHPRICE       every pre-dispatch run: the RRP forecast per region for each
                       half-hour (DATETIME = period end) from the run's first period
                       (PREDISPATCH_RUN_DATETIME = its end) to the end of the next trading
                       day; ``LASTCHANGED`` is when the run was published (about 29 minutes
                       before its first period ends)
=====================  ====================================================================

Rows are checked as the price reports are: a column missing, a value that is not a
number or a time, a second row for the same key (duplicates) are errors naming the file
and the row; a file cut short (a truncated zip or parquet) is an error, never a partial
table.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from market_emulator.dataset import PROVENANCE_SUFFIX, read_table_file, sha256_of
from market_emulator.mms import MmsFormatError, read_reports

__all__ = ["MMS_KEYS", "MonthlyTable", "MonthlyTableError", "Predispatch", "dispatch_prices",
           "load_predispatch", "predispatch_runs", "read_table", "run_end_of_seqno",
           "trading_prices"]

log = logging.getLogger(__name__)


MMS_KEYS = {"DISPATCHPRICE": "DISPATCH.PRICE", "PREDISPATCHPRICE": "PREDISPATCH.REGION_PRICES"}
"""Each table's name in an MMS CSV's ``I`` row (``<name>,<sub-name>``)."""


class MonthlyTableError(ValueError):
    """A monthly table that cannot be read as one (the file and the reason)."""


@dataclass(frozen=True)
class MonthlyTable:
    """One table of one file, AEMO's column names, every value as read."""

    name: str
    frame: pd.DataFrame
    provenance: dict[str, object]


def read_table(path: str | Path, table: str) -> MonthlyTable:
    """``table`` (e.g. ``"DISPATCHPRICE"``) from a NEMOSIS parquet or AEMO's zipped (or
    plain) MMS CSV; :class:`MonthlyTableError` for a file that is not that table whole."""
    path = Path(path)
    if not path.exists():
        raise MonthlyTableError(f"{path}: no such file")
    prov: dict[str, object] = {"name": path.name, "bytes": path.stat().st_size,
                               "sha256": sha256_of(path), "table": table}
    suffix = path.suffix.lower()
    if suffix == ".parquet":
        try:
            frame = pd.read_parquet(path)
        except Exception as exc:  # pyarrow raises several types for a cut or foreign file
            raise MonthlyTableError(f"{path.name}: not a readable parquet file ({exc})") from exc
        prov.update(format="parquet (NEMOSIS)", version=None)
    elif suffix in (".zip", ".csv"):
        try:
            reports = list(read_reports(path, strict=True))
        except (MmsFormatError, OSError, EOFError) as exc:
            raise MonthlyTableError(f"{path.name}: {exc}") from exc
        parts = []
        version = None
        for report in reports:
            try:
                t = report.table(MMS_KEYS.get(table, table))
            except KeyError as exc:
                raise MonthlyTableError(f"{path.name}: no {table} table in it") from exc
            version = t.version
            parts.append(pd.DataFrame({c: t.column(c) for c in t.columns}))
        if not parts:
            raise MonthlyTableError(f"{path.name}: no report in it")
        frame = pd.concat(parts, ignore_index=True)
        prov.update(format="MMS CSV (AEMO)", version=version)
    else:
        raise MonthlyTableError(f"{path.name}: neither .parquet nor .zip/.csv")
    return MonthlyTable(table, frame, prov)


def _column(t: MonthlyTable, name: str) -> pd.Series:
    if name not in t.frame.columns:
        raise MonthlyTableError(f"{t.provenance['name']}: {t.name} has no {name} column "
                                f"(has {', '.join(map(str, t.frame.columns[:12]))}...)")
    return t.frame[name]


def _times(t: MonthlyTable, name: str) -> np.ndarray:
    raw = _column(t, name)
    if pd.api.types.is_datetime64_any_dtype(raw):
        out = raw.to_numpy().astype("datetime64[s]")
        bad = np.flatnonzero(np.isnat(out))
    else:
        text = raw.astype(str).str.strip().str.replace("/", "-", regex=False)
        parsed = pd.to_datetime(text, format="ISO8601", errors="coerce")
        out = parsed.to_numpy().astype("datetime64[s]")
        bad = np.flatnonzero(parsed.isna().to_numpy())
    if bad.size:
        raise MonthlyTableError(f"{t.provenance['name']}: row {bad[0] + 1}: {name} = "
                                f"{raw.iloc[bad[0]]!r} is not a time")
    return out


def _numbers(t: MonthlyTable, name: str) -> np.ndarray:
    raw = _column(t, name)
    if raw.dtype == np.float32:
        # NEMOSIS stores some prices as float32: back to the shortest decimal that is
        # that float32 (AEMO publishes at most five decimals), not its float64 widening.
        values = raw.to_numpy().astype(str).astype(float)
    else:
        values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise MonthlyTableError(f"{t.provenance['name']}: row {bad[0] + 1}: {name} = "
                                f"{raw.iloc[bad[0]]!r} is not a finite number")
    return values


def _unique(t: MonthlyTable, frame: pd.DataFrame, key: list[str]) -> None:
    dup = frame.duplicated(key, keep=False).to_numpy()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        row = ", ".join(f"{k} {frame[k].iloc[i]}" for k in key)
        raise MonthlyTableError(f"{t.provenance['name']}: {int(dup.sum())} rows share their "
                                f"key with another ({row}): a table holds one row per key")


def dispatch_prices(t: MonthlyTable) -> pd.DataFrame:
    """DISPATCHPRICE as a table: ``interval_end`` (NEM time), ``region``,
    ``rrp_aud_per_mwh``; ``INTERVENTION = 0`` rows; sorted; one row per key."""
    keep = _numbers(t, "INTERVENTION") == 0
    frame = pd.DataFrame({
        "interval_end": _times(t, "SETTLEMENTDATE"),
        "region": _column(t, "REGIONID").astype(str).str.strip().to_numpy(),
        "rrp_aud_per_mwh": _numbers(t, "RRP"),
    })[keep]
    _unique(t, frame, ["interval_end", "region"])
    return frame.sort_values(["region", "interval_end"], ignore_index=True)


def trading_prices(five_min: pd.DataFrame) -> pd.DataFrame:
    """The 30-minute trading price of each region and half-hour: the mean of its six
    five-minute RRPs (the NEM's settlement before five-minute settlement, October 2021);
    a half-hour with fewer than six is an error."""
    ends = five_min["interval_end"].to_numpy().astype("datetime64[m]")
    minutes = (ends - ends.astype("datetime64[h]")).astype(np.int64)
    # The half-hour an interval belongs to ends at the next :00 or :30 (or at its own).
    up = (-minutes) % 30
    half = ends + up.astype("timedelta64[m]")
    frame = pd.DataFrame({"interval_end": half, "region": five_min["region"].to_numpy(),
                          "rrp_aud_per_mwh": five_min["rrp_aud_per_mwh"].to_numpy()})
    g = frame.groupby(["region", "interval_end"], sort=True)["rrp_aud_per_mwh"]
    count, mean = g.count(), g.mean()
    short = count[count != 6]
    if not short.empty:
        (region, end), n = next(iter(short.items()))
        raise MonthlyTableError(f"{region} half-hour ending {end}: {n} five-minute prices, "
                                "not 6")
    return mean.reset_index()


def run_end_of_seqno(t: MonthlyTable) -> np.ndarray:
    """The end of each row's run's first period from ``PREDISPATCHSEQNO``, AEMO's run id
    ``YYYYMMDDPP``: period ``PP`` (1 to 48) of the trading day ``YYYYMMDD``, which begins
    at 04:00 NEM time, so that period 01 ends at 04:30. The report tables
    (PUBLIC_PREDISPATCHIS) carry only this; the monthly table also has it written out as
    PREDISPATCH_RUN_DATETIME (the two agree on every row of January 2021: tested)."""
    raw = _column(t, "PREDISPATCHSEQNO").astype(str).str.strip().str.strip('"')
    ok = raw.str.fullmatch(r"\d{10}").to_numpy()
    period = np.where(ok, pd.to_numeric(raw.str[8:], errors="coerce").fillna(0), 0)
    day = pd.to_datetime(raw.where(ok).str[:8], format="%Y%m%d", errors="coerce")
    bad = np.flatnonzero(~ok | (period < 1) | (period > 48) | day.isna().to_numpy())
    if bad.size:
        raise MonthlyTableError(f"{t.provenance['name']}: row {bad[0] + 1}: PREDISPATCHSEQNO = "
                                f"{raw.iloc[bad[0]]!r} is not YYYYMMDDPP (PP 01 to 48)")
    return (day.to_numpy().astype("datetime64[s]") + np.timedelta64(4, "h")
            + period.astype(np.int64) * np.timedelta64(30, "m"))


def predispatch_runs(t: MonthlyTable) -> pd.DataFrame:
    """PREDISPATCHPRICE (the monthly table, or a PUBLIC_PREDISPATCHIS report's
    PREDISPATCH.REGION_PRICES) as a table: ``run_end`` (PREDISPATCH_RUN_DATETIME, or from
    PREDISPATCHSEQNO where the table has no such column: :func:`run_end_of_seqno`; the
    end of the run's first period), ``published`` (LASTCHANGED), ``region``,
    ``period_end`` (DATETIME), ``rrp_aud_per_mwh``; ``INTERVENTION = 0``; one row per
    key."""
    keep = _numbers(t, "INTERVENTION") == 0
    frame = pd.DataFrame({
        "run_end": (_times(t, "PREDISPATCH_RUN_DATETIME")
                    if "PREDISPATCH_RUN_DATETIME" in t.frame.columns else run_end_of_seqno(t)),
        "published": _times(t, "LASTCHANGED"),
        "region": _column(t, "REGIONID").astype(str).str.strip().to_numpy(),
        "period_end": _times(t, "DATETIME"),
        "rrp_aud_per_mwh": _numbers(t, "RRP"),
    })[keep]
    _unique(t, frame, ["run_end", "region", "period_end"])
    return frame.sort_values(["region", "run_end", "period_end"], ignore_index=True)


# ---------------------------------------------------------------------------- the files
PREDISPATCH_COLUMNS = ("run_end", "published", "region", "period_end", "rrp_aud_per_mwh")
"""The shipped pre-dispatch table: one row per run, region and period (NEM time)."""


def _iso(t: np.ndarray) -> np.ndarray:
    return np.datetime_as_string(np.asarray(t, dtype="datetime64[s]"), unit="s")


def _write_gz(path: Path, header: tuple[str, ...], columns: list[np.ndarray]) -> None:
    import gzip
    import io

    text = io.StringIO()
    text.write(",".join(header) + "\n")
    for row in zip(*columns, strict=True):
        text.write(",".join(row) + "\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    # mtime=0 and no file name in the header: the same sources give the same bytes.
    with path.open("wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0,
                                               compresslevel=9) as gz:
        gz.write(text.getvalue().encode("ascii"))


def _floats(values) -> np.ndarray:
    return np.array([repr(float(v)) for v in values], dtype=object)


def build_monthly(dispatch: str | Path, predispatch: str | Path, out_dir: str | Path,
                  *, stem: str) -> dict[str, dict]:
    """From a month's DISPATCHPRICE and PREDISPATCHPRICE (either format): the price
    dataset ``<stem>.csv.gz`` (the columns of :mod:`market_emulator.dataset`; five-minute
    RRPs and the 30-minute trading prices; no demand: these tables have none) and the
    pre-dispatch table ``<stem>_predispatch.csv.gz``, each beside its provenance."""
    import json

    from market_emulator.dataset import COLUMNS

    out_dir = Path(out_dir)
    d_table = read_table(dispatch, "DISPATCHPRICE")
    p_table = read_table(predispatch, "PREDISPATCHPRICE")
    five = dispatch_prices(d_table)
    half = trading_prices(five)
    rows = pd.concat([five.assign(resolution_min=5), half.assign(resolution_min=30)],
                     ignore_index=True).sort_values(
        ["resolution_min", "region", "interval_end"], ignore_index=True)
    prices = out_dir / f"{stem}.csv.gz"
    _write_gz(prices, COLUMNS, [_iso(rows["interval_end"].to_numpy()),
                                rows["region"].to_numpy(dtype=object),
                                rows["resolution_min"].astype(str).to_numpy(dtype=object),
                                np.full(len(rows), "", dtype=object),
                                _floats(rows["rrp_aud_per_mwh"])])
    runs = predispatch_runs(p_table)
    forecasts = out_dir / f"{stem}_predispatch.csv.gz"
    _write_gz(forecasts, PREDISPATCH_COLUMNS, [
        _iso(runs["run_end"].to_numpy()), _iso(runs["published"].to_numpy()),
        runs["region"].to_numpy(dtype=object), _iso(runs["period_end"].to_numpy()),
        _floats(runs["rrp_aud_per_mwh"])])
    out = {}
    for path, what, sources in (
            (prices, "Regional price (RRP) of the NEM from AEMO's monthly DISPATCHPRICE table: "
                     "the five-minute RRP (INTERVENTION = 0) and the 30-minute trading price, "
                     "the mean of the six five-minute RRPs of each half-hour. demand_mw is "
                     "empty: the table has no demand.", [d_table.provenance]),
            (forecasts, "AEMO's pre-dispatch price forecasts from the monthly PREDISPATCHPRICE "
                        "table: every run (run_end = PREDISPATCH_RUN_DATETIME, the end of its "
                        "first period; published = LASTCHANGED), region and 30-minute period "
                        "(period_end = DATETIME), RRP, INTERVENTION = 0.",
             [p_table.provenance])):
        prov = {"data": "AEMO", "description": what,
                "licence": "AEMO copyright permissions notice (public MMS data)",
                "timezone": "NEM time (UTC+10:00, no daylight saving)",
                "file": path.name, "file_sha256": sha256_of(path),
                "rows": int(len(rows) if path == prices else len(runs)),
                "source_files": sources, "built_by": "pricemaker data monthly"}
        path.with_name(path.name + PROVENANCE_SUFFIX).write_text(json.dumps(prov, indent=1) + "\n")
        out[path.name] = prov
    return out


@dataclass(frozen=True)
class Predispatch:
    """The pre-dispatch runs of one region, as arrays (NEM time)."""

    region: str
    run_end: np.ndarray
    """``datetime64[s]``, one per run, increasing."""
    published: np.ndarray
    period_end: list[np.ndarray]
    """Per run, its periods' ends (increasing, 30 minutes apart)."""
    rrp_aud_per_mwh: list[np.ndarray]

    @classmethod
    def from_rows(cls, region: str, run: np.ndarray, published: np.ndarray,
                  period: np.ndarray, rrp: np.ndarray, *, name: str) -> "Predispatch":
        """Runs from one row per (run, period), in any order, checked: each run's periods
        start at the run's end, 30 minutes apart, under one publication time, published
        before its first period ends (:class:`MonthlyTableError` naming the run)."""
        order = np.lexsort((period, run))
        run, pub, per, rrp = run[order], published[order], period[order], rrp[order]
        starts = np.flatnonzero(np.r_[True, run[1:] != run[:-1]]) if run.size else \
            np.zeros(0, dtype=np.int64)
        stops = np.r_[starts[1:], run.size]
        periods, prices = [], []
        half = np.timedelta64(30, "m")
        for a, b in zip(starts, stops, strict=True):
            p = per[a:b]
            if p[0] != run[a] or np.any(np.diff(p) != half) or np.any(pub[a:b] != pub[a]) \
                    or pub[a] > run[a]:
                raise MonthlyTableError(f"{name}: run {run[a]} ({region}): its periods must "
                                        "start at the run's end, 30 minutes apart, one "
                                        "publication time, before the first period ends")
            periods.append(p)
            prices.append(rrp[a:b])
        return cls(region, run[starts], pub[starts], periods, prices)

    def forecast_for(self, gate: np.datetime64, end: np.datetime64, horizon: int
                     ) -> tuple[int, np.ndarray] | str:
        """The forecast known at ``gate`` for the interval ending ``end`` and after: the
        latest run published at or before the gate (LASTCHANGED <= gate), its periods
        from ``end`` on, at most ``horizon`` of them; ``(run index, prices)``, or why
        there is none (no run published yet, or the latest does not forecast ``end``).
        The one rule of the emulator (:mod:`market_emulator.scenario`) and the feed
        (:mod:`market_emulator.predispatch`)."""
        r = int(np.searchsorted(self.published, np.datetime64(gate, "s"), side="right")) - 1
        if r < 0:
            return f"no {self.region} run was published by {gate}"
        periods = self.period_end[r]
        e = np.datetime64(end, "s")
        j = int(np.searchsorted(periods, e))
        if j >= periods.size or periods[j] != e:
            return (f"the latest {self.region} run published by {gate} (ending "
                    f"{self.run_end[r]}) does not forecast the interval ending {end}")
        return r, self.rrp_aud_per_mwh[r][j:j + horizon]


def load_predispatch(path: str | Path, region: str, *,
                     check_provenance: bool = True) -> Predispatch:
    """One region of a shipped pre-dispatch table, checked (columns, times, numbers, one
    row per key, each run's periods 30 minutes apart from its first, published before
    its first period ends; the file's SHA-256 that of its provenance)."""
    path = Path(path)
    if not path.exists():
        raise MonthlyTableError(f"{path}: no such pre-dispatch table")
    frame = read_table_file(path, PREDISPATCH_COLUMNS, MonthlyTableError,
                            check_provenance=check_provenance)
    frame = frame[frame["region"] == region]
    if frame.empty:
        raise MonthlyTableError(f"{path.name}: no pre-dispatch run for {region}")
    t = MonthlyTable("predispatch", frame.reset_index(drop=True), {"name": path.name})
    run, pub, per = (_times(t, c) for c in ("run_end", "published", "period_end"))
    rrp = _numbers(t, "rrp_aud_per_mwh")
    _unique(t, t.frame, ["run_end", "period_end"])
    return Predispatch.from_rows(region, run, pub, per, rrp, name=path.name)
