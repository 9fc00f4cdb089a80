"""The bids a feed run made, in AEMO's own layout: BIDDAYOFFER_D and BIDPEROFFER_D.

AEMO publishes every participant's energy offer in two MMS tables (the real ones of April
and May 2018 are in ``../shared/data/aemo/mmsdm_trimmed_nemosis/``):

- **BIDDAYOFFER_D** (v2), one row per unit and offer of a trading day: the ten band
  prices (PRICEBAND1..10, $/MWh), the offer time (OFFERDATE), the rebid explanation and
  ENTRYTYPE (``DAILY``: the day's first offer; ``REBID``: a later one);
- **BIDPEROFFER_D** (v2), one row per unit and dispatch interval: the availability of each
  band (BANDAVAIL1..10, MW), MAXAVAIL, the trading period (PERIODID) and the interval
  (INTERVAL_DATETIME, its end).

A battery offered then as two units (pre-2024 registration, before the integrated
resource provider's single bidirectional unit): a scheduled generator (its discharge,
``feed.duid_generation``) and a scheduled load (its charge, ``feed.duid_load``), under
one participant (``feed.participant_id``). A load band buys its MW while the price is at
or below the band's price (the demand_bid rule, as this project's band bids are built).

What is written is what the bidder bid and the shadow market settled: a
:class:`~gateway.messages.BandBid` as it is; a single pair as its one-band form
(:func:`foundation.bands.pair_as_bands`), whose prices move with the pair every interval.
The NEM fixes a day's band prices at its first offer and refuses a rebid that changes
them: each such offer is still written (it is what was bid) and counted
(``price_changes``): such bids could not be submitted as they are. ``mpc_dp_bands`` or
``mpc.bids: bands`` bid as the NEM takes it.

Offer times are the gate times (the interval's start, NEM time) at which the bid was
due, not the wall clock: a replay of 2018 writes 2018's times. The files are rebuilt
from two part files (plain CSV rows, appended and flushed as bids come) at the end of
every run, so a killed or resumed run loses no row.

Not done (a real submission needs it): AEMO takes bids through its Markets Portal or its
bid and offer web API (a registered participant, certificates, the participant's own
DUIDs and bid validation), not a file; nothing here submits anything.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

from foundation.bands import N_BANDS, TRADING_DAY_START, pair_as_bands, trading_day
from gateway.messages import BandBid, Bid

__all__ = ["BIDDAYOFFER_COLUMNS", "BIDPEROFFER_COLUMNS", "AemoBidWriter", "AemoBidsError",
           "BidUnits"]

BIDDAYOFFER_COLUMNS = (
    "SETTLEMENTDATE", "DUID", "BIDTYPE", "BIDSETTLEMENTDATE", "OFFERDATE", "VERSIONNO",
    "PARTICIPANTID", "DAILYENERGYCONSTRAINT", "REBIDEXPLANATION",
    *(f"PRICEBAND{i}" for i in range(1, N_BANDS + 1)),
    "MINIMUMLOAD", "T1", "T2", "T3", "T4", "NORMALSTATUS", "LASTCHANGED", "MR_FACTOR",
    "ENTRYTYPE")
"""BIDDAYOFFER_D version 2, as AEMO's MMSDM delivers it."""
BIDPEROFFER_COLUMNS = (
    "SETTLEMENTDATE", "DUID", "BIDTYPE", "BIDSETTLEMENTDATE", "OFFERDATE", "PERIODID",
    "VERSIONNO", "MAXAVAIL", "FIXEDLOAD", "ROCUP", "ROCDOWN", "ENABLEMENTMIN",
    "ENABLEMENTMAX", "LOWBREAKPOINT", "HIGHBREAKPOINT",
    *(f"BANDAVAIL{i}" for i in range(1, N_BANDS + 1)),
    "LASTCHANGED", "PASAAVAILABILITY", "INTERVAL_DATETIME", "MR_CAPACITY")
"""BIDPEROFFER_D version 2."""
FIVE_MINUTE_SETTLEMENT = datetime(2021, 10, 1, 0, 5)
"""From this interval's end on, trading periods are five minutes (288 a day)."""
_MMS_TIME = "%Y/%m/%d %H:%M:%S"
_DUID = re.compile(r"^[A-Z0-9_]{1,10}$")


@dataclass(frozen=True)
class BidUnits:
    """Who bids: the two units of the battery and its participant (MMS ids, at most ten
    upper-case letters, digits or underscores)."""

    duid_generation: str
    duid_load: str
    participant_id: str

    def __post_init__(self) -> None:
        for name in ("duid_generation", "duid_load", "participant_id"):
            if not _DUID.match(getattr(self, name)):
                raise ValueError(f"feed.{name} {getattr(self, name)!r}: AEMO ids are 1 to 10 "
                                 "upper-case letters, digits or underscores")
        if self.duid_generation == self.duid_load:
            raise ValueError("feed.duid_generation and feed.duid_load must differ")


def _t(x: datetime) -> str:
    return x.strftime(_MMS_TIME)


def _num(x: float) -> str:
    """A number as AEMO writes it: no trailing zeros (``102``, ``-979.9``, ``0``)."""
    return f"{x:.6f}".rstrip("0").rstrip(".") if x != int(x) else str(int(x))


def _pair(bid: Bid, day: str, floor: float, cap: float) -> BandBid:
    """A single pair as bands: :func:`pair_as_bands`, or, for a pair at the cap (a
    purchase at any price), its MW in the tenth band at the cap, the nine below it a cent
    apart."""
    if bid.price_aud_per_mwh < cap:
        return pair_as_bands(bid.price_aud_per_mwh, bid.power_mw, day,
                             floor_aud_per_mwh=floor, cap_aud_per_mwh=cap)
    prices = tuple(round(cap - (N_BANDS - 1 - i) * 0.01, 2) for i in range(N_BANDS))
    zero = (0.0,) * (N_BANDS - 1)
    gen, load = max(bid.power_mw, 0.0), max(-bid.power_mw, 0.0)
    return BandBid(trading_day=day, generation_price_aud_per_mwh=prices,
                   generation_mw=zero + (gen,), max_generation_mw=gen,
                   load_price_aud_per_mwh=prices, load_mw=zero + (load,), max_load_mw=load)


class AemoBidsError(ValueError):
    """A part file a resumed run cannot continue from (the text says where and what to do)."""


_FIX = "; move OUT/aemo_bids away to start its tables afresh"


class AemoBidWriter:
    """Collects the bids of a run into ``out/aemo_bids/`` and writes the two tables."""

    def __init__(self, out_dir: Path, units: BidUnits, *, max_power_mw: float,
                 resolution_min: int) -> None:
        self.dir = Path(out_dir) / "aemo_bids"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.units = units
        self.max_power_mw = max_power_mw
        self.step = timedelta(minutes=resolution_min)
        self.price_changes = 0
        """Offers whose band prices differ from their trading day's first (the NEM
        refuses such a rebid)."""
        self.offers = 0
        self._day_parts = self.dir / "biddayoffer_d.part"
        self._per_parts = self.dir / "bidperoffer_d.part"
        self._last: dict[str, tuple] = {}
        """By unit: (trading day, its first prices, the last offer's prices and MW)."""
        self._restore()

    # ------------------------------------------------------------------ collecting
    def add(self, bid: Bid, interval_end: datetime, *, floor_aud_per_mwh: float,
            cap_aud_per_mwh: float) -> None:
        """The bid that counted for the interval ending ``interval_end``."""
        day = trading_day(interval_end)
        bands = bid.bands if bid.bands is not None else _pair(bid, day, floor_aud_per_mwh,
                                                              cap_aud_per_mwh)
        gate = interval_end - self.step
        day_rows, per_rows = [], []
        for duid, prices, mw, max_mw in self._sides(bands):
            last = self._last.get(duid)
            offer = (prices, mw, max_mw)
            first = last is None or last[0] != day
            if first or last[2] != offer:
                changed = not first and last[1] != prices
                self.price_changes += changed
                self.offers += 1
                reason = bands.rebid_reason or ("daily bid" if first else "rebid")
                day_rows.append(self._day_row(duid, day, gate, prices, reason,
                                              "DAILY" if first else "REBID"))
                self._last[duid] = (day, prices if first else last[1], offer, gate)
            offered = self._last[duid][3]
            per_rows += self._per_rows(duid, day, offered, interval_end, mw, max_mw)
        self._append(self._day_parts, day_rows)
        self._append(self._per_parts, per_rows)

    def _sides(self, b: BandBid):
        u = self.units
        return ((u.duid_generation, tuple(b.generation_price_aud_per_mwh), tuple(b.generation_mw),
                 b.max_generation_mw),
                (u.duid_load, tuple(b.load_price_aud_per_mwh), tuple(b.load_mw), b.max_load_mw))

    def _day_row(self, duid: str, day: str, offered: datetime, prices, reason: str,
                 entry: str) -> list[str]:
        d = f"{day.replace('-', '/')} 00:00:00"
        # The explanation as AEMO's: "HHMM A|P text" (A: the reason arose at the time
        # given, P: foreseen); ours is a plan that changed: foreseen by it.
        why = f"{offered:%H%M} P {reason}"[:500]
        return [d, duid, "ENERGY", d, _t(offered), "1", self.units.participant_id, "0", why,
                *map(_num, prices), "0", "0", "0", "0", "0", "", _t(offered), "0", entry]

    def _per_rows(self, duid: str, day: str, offered: datetime, interval_end: datetime,
                  mw, max_mw: float) -> list[list[str]]:
        d = f"{day.replace('-', '/')} 00:00:00"
        day_start = datetime.fromisoformat(day) + TRADING_DAY_START
        period_len = timedelta(minutes=5 if interval_end >= FIVE_MINUTE_SETTLEMENT else 30)
        rows = []
        # One row per dispatch interval (five minutes) of the interval, as the _D table.
        k = round(self.step / timedelta(minutes=5))
        for j in range(k - 1, -1, -1):
            end = interval_end - j * timedelta(minutes=5)
            period = (end - day_start - timedelta(microseconds=1)) // period_len + 1
            ramp = _num(self.max_power_mw)  # MW/min: a battery ramps fully within a minute
            rows.append([d, duid, "ENERGY", d, _t(offered), str(period), "1",
                         _num(max_mw), "0", ramp, ramp, "0", "0", "0", "0", *map(_num, mw),
                         _t(offered), _num(max_mw), _t(end), "0"])
        return rows

    @staticmethod
    def _append(path: Path, rows: list[list[str]]) -> None:
        if not rows:
            return
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(rows)
        with path.open("a") as f:
            f.write(buf.getvalue())
            f.flush()

    def _restore(self) -> None:
        """A resumed run: the offers in force from the part files (a row cut by a kill is
        dropped)."""
        for path in (self._day_parts, self._per_parts):
            if path.exists():
                data = path.read_bytes()
                if data and not data.endswith(b"\n"):
                    with path.open("r+b") as f:
                        f.truncate(data.rfind(b"\n") + 1)
        if not self._day_parts.exists():
            return
        day = {c: i for i, c in enumerate(BIDDAYOFFER_COLUMNS)}
        per_col = {c: i for i, c in enumerate(BIDPEROFFER_COLUMNS)}
        band = day["PRICEBAND1"], per_col["BANDAVAIL1"]
        per: dict[str, tuple[tuple[float, ...], float]] = {}
        for n, r in self._rows(self._per_parts, len(BIDPEROFFER_COLUMNS)):
            per[r[per_col["DUID"]]] = (tuple(self._float(x, self._per_parts, n)
                                             for x in r[band[1]:band[1] + N_BANDS]),
                                       self._float(r[per_col["MAXAVAIL"]], self._per_parts, n))
        for n, r in self._rows(self._day_parts, len(BIDDAYOFFER_COLUMNS)):
            duid = r[day["DUID"]]
            trading = r[day["SETTLEMENTDATE"]][:10].replace("/", "-")
            prices = tuple(self._float(x, self._day_parts, n)
                           for x in r[band[0]:band[0] + N_BANDS])
            try:
                offered = datetime.strptime(r[day["OFFERDATE"]], _MMS_TIME)
            except ValueError as exc:
                raise AemoBidsError(f"{self._day_parts} line {n}: {exc}{_FIX}") from exc
            first = self._last.get(duid)
            if r[day["ENTRYTYPE"]] == "DAILY" or first is None or first[0] != trading:
                first_prices = prices
            else:
                first_prices = first[1]
                self.price_changes += prices != first_prices
            self.offers += 1
            mw, max_mw = per.get(duid, ((), -1.0))
            self._last[duid] = (trading, first_prices, (prices, mw, max_mw), offered)

    @staticmethod
    def _rows(path: Path, width: int):
        """(line, row) of a part file, each row of ``width`` fields."""
        if not path.exists():
            return
        with path.open(newline="") as f:
            for n, r in enumerate(csv.reader(f), start=1):
                if len(r) != width:
                    raise AemoBidsError(f"{path} line {n}: {len(r)} fields, not {width}{_FIX}")
                yield n, r

    @staticmethod
    def _float(text: str, path: Path, line: int) -> float:
        try:
            return float(text)
        except ValueError:
            raise AemoBidsError(f"{path} line {line}: {text[:40]!r} is not a number{_FIX}") \
                from None

    # ------------------------------------------------------------------ the files
    def finish(self) -> tuple[Path, Path]:
        """Both tables as MMS reports (``C`` header, ``I`` row, ``D`` rows, footer with the
        line count), rebuilt from every bid of the run so far."""
        now = datetime.now()
        out = []
        for table, columns, part in (("BIDDAYOFFER_D", BIDDAYOFFER_COLUMNS, self._day_parts),
                                     ("BIDPEROFFER_D", BIDPEROFFER_COLUMNS, self._per_parts)):
            rows = []
            if part.exists():
                with part.open(newline="") as f:
                    rows = list(csv.reader(f))
            buf = io.StringIO()
            w = csv.writer(buf, lineterminator="\n")
            w.writerow(["C", "PRICEMAKER", f"DVD_{table}", "PRICEMAKER", "PUBLIC",
                        now.strftime("%Y/%m/%d"), now.strftime("%H:%M:%S"), "", "", ""])
            w.writerow(["I", "BID", table, "2", *columns])
            for r in rows:
                w.writerow(["D", "BID", table, "2", *r])
            text = buf.getvalue()
            n = text.count("\n") + 1
            text += f'C,"END OF REPORT",{n}\n'
            path = self.dir / f"PUBLIC_DVD_{table}.CSV"
            tmp = path.with_suffix(".tmp")
            tmp.write_text(text)
            tmp.replace(path)
            out.append(path)
        return out[0], out[1]
