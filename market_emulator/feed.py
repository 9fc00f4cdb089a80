"""The real market feed's pure core: AEMO reports in, an ordered interval stream out,
a forecast from the stream, and the shadow settlement of a bid.

- :func:`intervals_of_report` reads one MMS report (DISPATCHIS, or the daily
  PUBLIC_PRICES) into region prices and demand: every ``I`` row is read, the newest
  version of each table is used, columns are selected by name, intervention rows are
  left out (``INTERVENTION`` = 0 is the market price), and a row that does not parse is
  rejected with its reason while the rest are kept.
- :class:`IntervalSequencer` orders what the reports give: duplicates (a table in two
  versions, a file downloaded twice) are dropped and counted, a late interval (older than
  the last one published) is dropped and counted, and a gap is reported; it is filled by
  carrying the last price forward only up to ``max_fill_intervals`` (0 by default: never).
- the forecast from the stream is :mod:`market_emulator.forecast`'s (the emulator's own
  forecasters known at bid time);
- :func:`shadow_settle`: AEMO takes no bids from us, so a bid is settled as a price-taker
  at the published price (optionally with an estimated linear price impact).

Times are NEM time (UTC+10), naive ``datetime`` of the interval's end (SETTLEMENTDATE).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime, timedelta

from foundation.bands import generation_steps, load_steps
from gateway.messages import BandBid
from market_emulator.mms import MmsFormatError, MmsReport, MmsTable, reports_from_bytes

__all__ = [
    "MAX_DEMAND_MW",
    "FeedInterval",
    "FileIntervals",
    "IntervalSequencer",
    "RowRejection",
    "ShadowResult",
    "intervals_of_file",
    "intervals_of_report",
    "parse_mms_time",
    "shadow_settle",
    "why_no_interval",
]


@dataclass(frozen=True)
class FeedInterval:
    """One region's published result for one interval."""

    interval_end: datetime
    region: str
    price_aud_per_mwh: float
    demand_mw: float
    resolution_min: int
    source: str
    """The report it came from."""
    estimated: bool = False
    """Not published: carried forward across a gap (see ``max_fill_intervals``)."""


@dataclass(frozen=True)
class RowRejection:
    source: str
    line: int | None
    reason: str


def parse_mms_time(value: str) -> datetime:
    """``2018/06/02 04:30:00`` (AEMO's form, quoted or not) as a naive NEM-time datetime."""
    return datetime.strptime(value.strip().strip('"'), "%Y/%m/%d %H:%M:%S")


# (table key, resolution) -> the table holding demand when it is not the price table.
_PRICE_TABLES: dict[int, tuple[tuple[str, str | None], ...]] = {
    5: (("DREGION", None), ("DISPATCH.PRICE", "DISPATCH.REGIONSUM"),
        ("TRADING.PRICE", "TRADING.REGIONSUM")),
    30: (("TREGION", None), ("TRADING.PRICE", "TRADING.REGIONSUM")),
}
READ_TABLES = tuple(dict.fromkeys(key for pairs in _PRICE_TABLES.values() for pair in pairs
                                  for key in pair if key is not None))
"""Every table the adapter reads; a report with none of them yields nothing."""
FIVE_MINUTE_SETTLEMENT = datetime(2021, 10, 1, 0, 5)
"""The first interval of five-minute settlement (NEM time): from it on, TRADING.PRICE (the
trading price, in TRADINGIS) is five-minute data, as DISPATCH's is."""


def _resolution_of(price_key: str, end: datetime) -> int:
    """The length in minutes of a price table's interval ending ``end``."""
    if price_key.startswith("TRADING"):
        return 5 if end >= FIVE_MINUTE_SETTLEMENT else 30
    return 30 if price_key == "TREGION" else 5


def _rows(table: MmsTable, region: str, value: str, source: str,
          rejected: list[RowRejection]) -> dict[datetime, float]:
    """``value`` of ``region``'s rows by interval end (intervention rows left out)."""
    try:
        cols = [table.columns.index(c) for c in ("SETTLEMENTDATE", "REGIONID", value)]
    except ValueError:
        rejected.append(RowRejection(source, table.first_line,
                                     f"{table.key} v{table.version} lacks SETTLEMENTDATE, "
                                     f"REGIONID or {value}"))
        return {}
    iv = table.columns.index("INTERVENTION") if "INTERVENTION" in table.columns else None
    out: dict[datetime, float] = {}
    for n, row in enumerate(table.rows):
        if row[cols[1]].strip() != region:
            continue
        if iv is not None and row[iv].strip() != "0":
            continue  # an intervention run's price is not the market price
        line = table.lines[n]
        try:
            end = parse_mms_time(row[cols[0]])
            v = float(row[cols[2]])
            if not math.isfinite(v):
                raise ValueError(f"{value} {row[cols[2]]!r} is not finite")
        except ValueError as exc:
            rejected.append(RowRejection(source, line, f"{table.key}: {exc}"))
            continue
        out.setdefault(end, v)
    return out


def intervals_of_report(report: MmsReport, region: str, resolution_min: int, *,
                        demand_of_price: Callable[[float], float] | None = None
                        ) -> tuple[list[FeedInterval], list[RowRejection]]:
    """The region's intervals at ``resolution_min`` in one report, and what was rejected.
    ``demand_of_price``: the demand is not read but made from the price
    (``feed.demand: shape``), so a price table without demand (TRADINGIS) yields
    intervals too."""
    rejected = [RowRejection(p.source, p.line, p.reason) for p in report.problems]
    out: list[FeedInterval] = []
    have = {t.key for t in report.tables}
    for price_key, demand_key in _PRICE_TABLES[resolution_min]:
        if price_key not in have:
            continue
        price = _rows(report.table(price_key), region, "RRP", report.source, rejected)
        price = {end: p for end, p in price.items()
                 if _resolution_of(price_key, end) == resolution_min}
        if demand_of_price is not None:
            out += [FeedInterval(end, region, p, float(demand_of_price(p)), resolution_min,
                                 report.source) for end, p in sorted(price.items())]
            continue
        if price and demand_key is not None and demand_key not in have:
            continue  # no demand in this report: why_no_interval says so
        if demand_key is None:
            demand = _rows(report.table(price_key), region, "TOTALDEMAND", report.source,
                           rejected)
        elif demand_key in have:
            demand = _rows(report.table(demand_key), region, "TOTALDEMAND", report.source,
                           rejected)
        else:
            demand = {}
        for end, p in sorted(price.items()):
            d = demand.get(end)
            if d is None:
                rejected.append(RowRejection(report.source, None,
                                             f"{price_key} {end}: no demand for {region}"))
                continue
            out.append(FeedInterval(end, region, p, d, resolution_min, report.source))
    return out, rejected


def why_no_interval(report: MmsReport, region: str, resolution_min: int) -> str:
    """Why a report yields no interval for ``region`` at ``resolution_min``: the reason
    its file is rejected with (a report that yields none is never silently "read")."""
    have = {t.key for t in report.tables}
    tables = ", ".join(sorted(f"{t.key} v{t.version}" for t in report.tables)) or "none"
    if not report.complete:
        return f"truncated ({report.cut}): nothing of it is published"
    read = [k for k in READ_TABLES if k in have]
    if not read:
        return (f"no table this adapter reads (it has {tables}; the adapter reads "
                f"{', '.join(READ_TABLES)})")
    for price_key, demand_key in _PRICE_TABLES[resolution_min]:
        if price_key in have and demand_key is not None and demand_key not in have:
            rows = _rows(report.table(price_key), region, "RRP", report.source, [])
            if any(_resolution_of(price_key, e) == resolution_min for e in rows):
                return (f"{price_key} has {region}'s {resolution_min}-minute price but the "
                        f"report carries no regional demand (no {demand_key}; TRADINGIS "
                        "has none since five-minute settlement): follow DISPATCHIS "
                        "(DISPATCH.REGIONSUM) or PUBLIC_PRICES (DREGION), which have both")
    other = 30 if resolution_min == 5 else 5
    for price_key, _ in _PRICE_TABLES[other]:
        if price_key in have:
            rows = _rows(report.table(price_key), region, "RRP", report.source, [])
            if any(_resolution_of(price_key, e) == other for e in rows):
                why = (" (TRADING.PRICE has been five-minute data since five-minute "
                       "settlement began on 1 October 2021)" if price_key.startswith("TRADING")
                       else "")
                return (f"{price_key} here is {other}-minute data{why}; the adapter runs at "
                        f"{resolution_min} minutes (data.resolution_min)")
    return f"no {resolution_min}-minute interval for {region} in it (it has {tables})"


MAX_DEMAND_MW = 100_000.0
"""A region's demand above this (the whole NEM peaks near 35 GW) is not a demand."""


@dataclass(frozen=True)
class FileIntervals:
    """What one fetched file gives: its intervals and what was rejected, ``("row",
    reason)`` for a row and ``("file", reason)`` for a file that yields no interval (every
    such file is named: none is silently "read")."""

    items: list[FeedInterval]
    rejected: list[tuple[str, str]]
    truncated: bool = False
    """Cut short: nothing of it is published (a live source may fetch it again)."""


def intervals_of_file(name: str, data: bytes, region: str, resolution_min: int,
                      limits: Callable[[datetime], tuple[float, float]], *,
                      demand_of_price: Callable[[float], float] | None = None
                      ) -> FileIntervals:
    """One file's intervals for ``region`` (a zip of reports or one CSV), each price within
    ``limits(interval_end)`` (floor, cap) and each demand within 0 to ``MAX_DEMAND_MW``
    (``demand_of_price``: see :func:`intervals_of_report`)."""
    try:
        reports = reports_from_bytes(name, data)
    except MmsFormatError as exc:
        return FileIntervals([], [("file", str(exc))])
    items: list[FeedInterval] = []
    rejected: list[tuple[str, str]] = []
    for r in reports:
        if not r.complete:
            return FileIntervals([], [("file", f"{r.source}: "
                                       f"{why_no_interval(r, region, resolution_min)}")],
                                 truncated=True)
        got, bad = intervals_of_report(r, region, resolution_min,
                                       demand_of_price=demand_of_price)
        kept = len(items)
        for it in got:
            floor, cap = limits(it.interval_end)
            if not floor <= it.price_aud_per_mwh <= cap:
                rejected.append(("row", f"{it.source}: {it.interval_end.isoformat()} RRP "
                                 f"{it.price_aud_per_mwh} $/MWh outside the floor and cap "
                                 f"in force [{floor}, {cap}]"))
            elif not 0.0 <= it.demand_mw <= MAX_DEMAND_MW:
                rejected.append(("row", f"{it.source}: {it.interval_end.isoformat()} demand "
                                 f"{it.demand_mw} MW outside [0, {MAX_DEMAND_MW:g}]"))
            else:
                items.append(it)
        rejected += [("row", f"{b.source}" + (f" line {b.line}" if b.line else "")
                      + f": {b.reason}") for b in bad]
        if len(items) == kept:
            rejected.append(("file", f"{r.source}: "
                             f"{why_no_interval(r, region, resolution_min)}"))
    return FileIntervals(items, rejected)


@dataclass
class SequencerStats:
    duplicates: int = 0
    late: int = 0
    gaps: list[tuple[str, str, int]] = field(default_factory=list)
    """(after, next published, intervals missing) for each gap."""
    filled: int = 0
    wrong_resolution: int = 0
    conflicts: list[str] = field(default_factory=list)
    """A second row for an interval with another price or demand: which was used (the
    first to arrive, published or pending) and which not, with their reports."""


_RECENT = 2016
"""Published intervals a sequencer remembers for conflicts (a week at five minutes)."""


class IntervalSequencer:
    """Orders intervals for publication; every oddity of the feed is counted."""

    def __init__(self, resolution_min: int, *, max_fill_intervals: int = 0,
                 last_published: datetime | None = None) -> None:
        self.step = timedelta(minutes=resolution_min)
        self.resolution_min = resolution_min
        self.max_fill = max_fill_intervals
        self.last: datetime | None = last_published
        self._last_interval: FeedInterval | None = None
        self._pending: dict[datetime, FeedInterval] = {}
        self._missing: set[datetime] = set()
        self._recent: dict[datetime, FeedInterval] = {}
        """The intervals published lately (the last ``_RECENT``): a later row for one of
        them with other values is named as a conflict."""
        self.stats = SequencerStats()

    def _conflict(self, used: FeedInterval | None, other: FeedInterval) -> None:
        """Count a duplicate; name it as a conflict when its values differ from the one
        used (None: published already, its values not kept)."""
        self.stats.duplicates += 1
        if used is not None and (used.price_aud_per_mwh, used.demand_mw) != (
                other.price_aud_per_mwh, other.demand_mw):
            self.stats.conflicts.append(
                f"{other.interval_end.isoformat()}: {used.price_aud_per_mwh} $/MWh, "
                f"{used.demand_mw} MW from {used.source} used (it came first); "
                f"{other.price_aud_per_mwh} $/MWh, {other.demand_mw} MW from "
                f"{other.source} not")

    def push(self, items: Iterable[FeedInterval]) -> None:
        for it in items:
            if it.resolution_min != self.resolution_min:
                self.stats.wrong_resolution += 1
            elif self.last is not None and it.interval_end <= self.last:
                # Behind the stream: an interval of a gap arriving now is late (it is not
                # published: the bidder has moved on); anything else was published already.
                if it.interval_end in self._missing:
                    self._missing.discard(it.interval_end)
                    self.stats.late += 1
                else:
                    self._conflict(self._recent.get(it.interval_end), it)
            elif it.interval_end in self._pending:
                self._conflict(self._pending[it.interval_end], it)
            else:
                self._pending[it.interval_end] = it

    def pop(self) -> list[FeedInterval]:
        """The intervals to publish now, in order; a gap to the next pending interval is
        reported (and filled with the last price when it is short enough)."""
        out: list[FeedInterval] = []
        while self._pending:
            end = min(self._pending)
            if self.last is not None and end > self.last + self.step:
                missing = int((end - self.last) / self.step) - 1
                prev = self._last_interval
                fill = missing <= self.max_fill and prev is not None
                if not fill:
                    self._missing.update(self.last + k * self.step for k in range(1, missing + 1))
                if fill:
                    for k in range(1, missing + 1):
                        filled = FeedInterval(self.last + k * self.step, prev.region,
                                              prev.price_aud_per_mwh, prev.demand_mw,
                                              self.resolution_min, "carried forward",
                                              estimated=True)
                        out.append(filled)
                        self.stats.filled += 1
                self.stats.gaps.append((self.last.isoformat(), end.isoformat(), missing))
            it = self._pending.pop(end)
            out.append(it)
            self.last = end
            self._last_interval = it
            self._recent[end] = it
            if len(self._recent) > _RECENT:
                del self._recent[next(iter(self._recent))]
        return out


@dataclass(frozen=True)
class ShadowResult:
    dispatched_power_mw: float
    """+ generated, - consumed (0: not dispatched)."""
    settlement_price_aud_per_mwh: float
    revenue_aud: float
    """settlement price x dispatched MW x interval hours (shadow: AEMO paid nothing)."""
    reason: str = ""


def shadow_settle(price_aud_per_mwh: float, bid_price_aud_per_mwh: float | None,
                  bid_power_mw: float, interval_hours: float, *,
                  impact_aud_per_mwh_per_mw: float = 0.0,
                  floor_aud_per_mwh: float = -1000.0,
                  cap_aud_per_mwh: float = 15000.0,
                  bands: BandBid | None = None,
                  load_rule: str = "demand_bid") -> ShadowResult:
    """Settle one bid against a published price.

    Price-taker (the default): an offer to generate at or below the price is dispatched
    in full, a bid to charge at or above the price is dispatched in full, and either is
    paid the published price. With ``impact_aud_per_mwh_per_mw`` > 0, the price the
    battery would have caused is estimated as ``price - impact x dispatched MW`` (selling
    lowers it, buying raises it), within the floor and cap, and the dispatched battery is
    settled at that price (the dispatch decision stays the one at the published price).

    A band bid (``bands``; the pair is then only its intended point): every generation
    band priced at or below the price and every load band at or above it, within their
    maximum availabilities.

    ``load_rule`` is the market's (``market.battery_load_rule``, the emulator's too):
    ``demand_bid``, the NEM's, as above; ``add_to_demand``, the paper's, a charge is added
    to the demand and served whatever its bid price (every load band, for a band bid)."""
    if load_rule not in ("demand_bid", "add_to_demand"):
        raise ValueError(f"unknown battery load rule {load_rule!r}")
    any_price = load_rule == "add_to_demand"
    if bid_price_aud_per_mwh is None:
        return ShadowResult(0.0, price_aud_per_mwh, 0.0, "no bid")
    if bands is not None:
        sold = sum(q for p, q in generation_steps(bands) if p <= price_aud_per_mwh)
        bought = sum(q for p, q in load_steps(bands) if any_price or p >= price_aud_per_mwh)
        bid_power_mw = sold - bought
        if bid_power_mw == 0.0:
            return ShadowResult(0.0, price_aud_per_mwh, 0.0, "no band cleared at the "
                                "published price")
        bid_price_aud_per_mwh = price_aud_per_mwh  # cleared, by construction
    if bid_power_mw == 0.0:
        return ShadowResult(0.0, price_aud_per_mwh, 0.0, "0 MW offered")
    if bid_power_mw > 0:
        cleared = bid_price_aud_per_mwh <= price_aud_per_mwh
    else:
        cleared = any_price or price_aud_per_mwh <= bid_price_aud_per_mwh
    if not cleared:
        return ShadowResult(0.0, price_aud_per_mwh, 0.0, "not cleared at the published price")
    settle = price_aud_per_mwh - impact_aud_per_mwh_per_mw * bid_power_mw
    settle = min(max(settle, floor_aud_per_mwh), cap_aud_per_mwh)
    return ShadowResult(bid_power_mw, settle, settle * bid_power_mw * interval_hours)
