"""The outputs of a run: ``intervals.csv`` (one row per interval) and ``summary.json``.

Accounting, stated once. Revenue of an interval is clearing price x dispatched MW x
interval hours (AUD): the uniform price is paid on every dispatched MWh, and charging
(negative MW) pays it. ``revenue_aud`` and ``revenue_per_day_aud`` use only this. The
paper's own figures use other accountings; they are reported beside it, labelled:

- ``paper_figure``: 2 x the mean over intervals of clearing price x dispatched MW (the
  accounting behind the paper's Table II, $/day in its text);
- ``authors_code_revenue_per_day``: clearing price x dispatched MW summed per day, with no
  interval-hours factor (the accounting of the authors' result files; SCENARIO.md).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import platform
from collections import Counter
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from gateway.messages import Bid, BidInfo

__all__ = ["INTERVAL_COLUMNS", "JOURNAL", "LEARNER_COLUMNS", "IntervalRecord", "JournalError",
           "Outcome", "append_record", "atomic_write", "daily_revenue", "interval_record", "journal_stamp",
           "package_versions", "read_journal", "risk", "risk_of", "summarize", "write_intervals_csv",
           "write_records", "write_summary"]

JOURNAL = "intervals.journal.jsonl"
"""The emulator's journal: one JSON line per cleared interval, flushed as it is cleared
(``kill -9`` loses at most the interval in flight); ``--resume`` continues from it."""


class JournalError(ValueError):
    """A journal that cannot be resumed from (the line and the reason)."""


def journal_stamp(journal: Path) -> Path:
    """Beside a journal, what it was written for: the fingerprint of each part of the
    scenario its records depend on, its span and its intervals (JSON). ``--resume``
    refuses a journal whose stamp another scenario's run does not match."""
    return journal.with_name(journal.name.removesuffix(".jsonl") + ".scenario.json")


def append_record(f, record: IntervalRecord) -> None:
    """One journal line (floats exactly, NaN as NaN) written to the OS, on a file opened
    unbuffered in binary (``open(path, "ab", buffering=0)``): a write that fails leaves
    nothing in a buffer that a later flush could append after the failure."""
    # (A shallow dict: the fields are numbers, strings and one tuple of strings;
    # dataclasses.asdict's deep copy was most of this hot path's time.)
    row = {field.name: getattr(record, field.name) for field in dataclasses.fields(record)}
    row["violation_kinds"] = list(record.violation_kinds)
    data = memoryview((json.dumps(row) + "\n").encode())
    while data:  # (a raw write may take part of it)
        data = data[f.write(data):]


def read_journal(path: Path) -> list[IntervalRecord]:
    """The records of a journal. A last line cut short (the interval in flight at a
    crash) is dropped; any other unreadable line is a :class:`JournalError`."""
    lines = path.read_text().split("\n")
    records = []
    for i, line in enumerate(lines, 1):
        if not line:
            continue
        try:
            row = json.loads(line)
            row["violation_kinds"] = tuple(row["violation_kinds"])
            records.append(IntervalRecord(**row))
        except (ValueError, TypeError, KeyError) as exc:
            if i == len(lines):  # no newline after it: the write was cut
                break
            raise JournalError(f"{path} line {i}: {exc}") from exc
    return records


def atomic_write(path: Path, write) -> None:
    """``write(file)`` into a temporary name beside ``path``, then rename: a failed write
    (a full disk, a crash) never leaves a ``path`` that looks complete."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with tmp.open("w", newline="") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise

INTERVAL_COLUMNS = (
    "interval_end",
    "demand_mw",
    "clearing_price_aud_per_mwh",
    "bid_price_aud_per_mwh",
    "bid_power_mw",
    "dispatched_power_mw",
    "soe_mwh",
    "revenue_aud",
    "shield_fired",
    "violation_before_shield",
    # Beyond the required columns: what a reader of the run needs next to them.
    "forecast_price_aud_per_mwh",
    "supervisor_bid_power_mw",
    "unserved_mw",
    "no_battery_price_aud_per_mwh",
    "bidder",
)
LEARNER_COLUMNS = ("actor_bid_power_mw", "k", "policy_version")
"""Written after the others when the controller learns."""


@dataclass(frozen=True)
class IntervalRecord:
    """One row of ``intervals.csv``; the column docs are in the README."""

    interval_end: str
    demand_mw: float
    clearing_price_aud_per_mwh: float
    bid_price_aud_per_mwh: float
    """NaN (an empty cell) when there was no bid."""
    bid_power_mw: float
    """+ generate, - charge, 0 no bid."""
    dispatched_power_mw: float
    soe_mwh: float
    """State of energy after the interval."""
    revenue_aud: float
    shield_fired: int
    violation_before_shield: int
    forecast_price_aud_per_mwh: float
    """The interval's price as forecast at bid time (the paper's: the no-battery price)."""
    supervisor_bid_power_mw: float
    """The supervisor's planned first step (NaN when it produced none)."""
    unserved_mw: float
    no_battery_price_aud_per_mwh: float = math.nan
    """The price the interval would have cleared at without the battery."""
    violation_kinds: tuple[str, ...] = ()
    violation_after_shield: int = 0
    market_rejected: int = 0
    controller_failed: int = 0
    actor_bid_power_mw: float | None = None
    """Learned controllers only (None, an empty cell, otherwise): the actor's MW."""
    k: float | None = None
    policy_version: int | None = None
    bidder: int | None = None
    """Which bidding process's bid counted: 1 the first whose bid counted in the run, 2 the
    next (a restarted bidder, or another taking over once the first fell silent); empty:
    no bid."""


class Cleared(Protocol):
    price_aud_per_mwh: float
    battery_dispatch_mw: float
    unserved_mw: float


class Outcome(Protocol):
    """What a market reports of one interval (the emulator's
    :class:`~market_emulator.env.IntervalOutcome` is one)."""

    interval_end: np.datetime64
    demand_mw: float
    forecast_price_aud_per_mwh: float
    no_battery_price_aud_per_mwh: float
    rejected: str | None
    clearing: Cleared
    soe_mwh: float
    revenue_aud: float


def interval_record(outcome: Outcome, bid: Bid | None, *, violation_after_shield: bool,
                    bidder: int | None = None) -> IntervalRecord:
    """The row of one interval: the market's outcome and the bid the bidder sent (with
    its :class:`~gateway.messages.BidInfo`) and the number of the process it came from
    (``bidder``; default 1 when there is a bid: one process); the same function for both
    runs."""
    info = bid.info if bid is not None and bid.info is not None else BidInfo()
    offered = bid is not None and not bid.abstain
    return IntervalRecord(
        interval_end=str(np.datetime_as_string(outcome.interval_end, unit="s")),
        demand_mw=outcome.demand_mw,
        clearing_price_aud_per_mwh=outcome.clearing.price_aud_per_mwh,
        bid_price_aud_per_mwh=bid.price_aud_per_mwh if offered else float("nan"),
        bid_power_mw=bid.power_mw if offered else 0.0,
        dispatched_power_mw=outcome.clearing.battery_dispatch_mw,
        soe_mwh=outcome.soe_mwh,
        revenue_aud=outcome.revenue_aud,
        shield_fired=int(info.shield_fired),
        violation_before_shield=int(bool(info.violations_before_shield)),
        forecast_price_aud_per_mwh=outcome.forecast_price_aud_per_mwh,
        supervisor_bid_power_mw=(info.supervisor_bid_power_mw if info.supervisor_bid_power_mw is not None
                             else float("nan")),
        unserved_mw=outcome.clearing.unserved_mw,
        no_battery_price_aud_per_mwh=outcome.no_battery_price_aud_per_mwh,
        violation_kinds=info.violations_before_shield,
        violation_after_shield=int(violation_after_shield),
        market_rejected=int(outcome.rejected is not None),
        controller_failed=int(info.controller_failed),
        actor_bid_power_mw=info.actor_bid_power_mw,
        k=info.k,
        policy_version=info.policy_version,
        bidder=None if bid is None else (bidder or 1),
    )


def _cell(value: object) -> object:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return value  # floats are written with repr: they read back exactly


def write_intervals_csv(path: Path, records: list[IntervalRecord]) -> None:
    learner = any(r.policy_version is not None for r in records)
    columns = INTERVAL_COLUMNS + (LEARNER_COLUMNS if learner else ())

    def write(f) -> None:
        w = csv.writer(f)
        w.writerow(columns)
        for r in records:
            w.writerow([_cell(getattr(r, c)) for c in columns])

    atomic_write(path, write)


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("pricemaker", "numpy", "scipy", "pandas", "proxsuite", "piqp", "gymnasium",
                 "msgspec", "matplotlib"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def summarize(records: list[IntervalRecord], *, scenario: str, controller: str,
              accounting: str, interval_hours: float, seed: int,
              cap_aud_per_mwh: np.ndarray | None = None,
              extra: dict[str, object] | None = None) -> dict[str, object]:
    """The run's figures, recomputed from its rows (so the two always agree);
    ``cap_aud_per_mwh``, the cap in force per row, for the risk figures."""
    n = len(records)
    days = n * interval_hours / 24.0
    price = np.array([r.clearing_price_aud_per_mwh for r in records])
    dispatched = np.array([r.dispatched_power_mw for r in records])
    bid = np.array([r.bid_power_mw for r in records])
    revenue = float(sum(r.revenue_aud for r in records))
    bid_total = float(np.abs(bid).sum())
    price_x_mw = price * dispatched
    kinds: Counter[str] = Counter()
    for r in records:
        kinds.update(r.violation_kinds)
    bids = int(np.count_nonzero(bid))
    summary: dict[str, object] = {
        "scenario": scenario,
        "controller": controller,
        "accounting": accounting,
        "intervals": n,
        "days": days,
        "revenue_aud": revenue,
        "revenue_per_day_aud": revenue / days if days else 0.0,
        "cleared_share": float(np.abs(dispatched).sum() / bid_total) if bid_total else 0.0,
        "generator_bid_share": float(np.count_nonzero(bid > 0) / bids) if bids else 0.0,
        "violations_before_shield_share":
            float(sum(r.violation_before_shield for r in records) / n) if n else 0.0,
        "violations_before_shield_by_kind": dict(sorted(kinds.items())),
        "violations_after_shield": int(sum(r.violation_after_shield for r in records)),
        "paper_figure": float(2.0 * price_x_mw.mean()) if n else 0.0,
        "authors_code_revenue_per_day": float(price_x_mw.sum() / days) if days else 0.0,
        "intervals_with_bid": bids,
        "intervals_generating": int(np.count_nonzero(dispatched > 0)),
        "intervals_charging": int(np.count_nonzero(dispatched < 0)),
        "market_rejected_bids": int(sum(r.market_rejected for r in records)),
        "unserved_mwh": float(sum(r.unserved_mw for r in records) * interval_hours),
        "mean_clearing_price_aud_per_mwh": float(price.mean()) if n else 0.0,
        "mean_forecast_price_aud_per_mwh":
            float(np.mean([r.forecast_price_aud_per_mwh for r in records])) if n else 0.0,
        "risk": risk(records, interval_hours, cap_aud_per_mwh),
        "seed": seed,
        "definitions": {
            "revenue_aud": "sum of clearing price x dispatched MW x interval hours",
            "cleared_share": "sum |dispatched MW| / sum |bid MW| (for a curve or bands, "
                             "bid MW is the intended point: above 1, the realised price "
                             "dispatched more than was planned)",
            "generator_bid_share": "intervals with a generator bid / intervals with a bid",
            "violations_before_shield_share": "intervals whose proposed bid was unsafe / intervals",
            "violations_after_shield": "intervals whose applied bid was unsafe (must be 0)",
            "paper_figure": "2 x mean over intervals of clearing price x dispatched MW "
                            "(the paper's Table II accounting)",
            "authors_code_revenue_per_day": "sum of clearing price x dispatched MW per day, "
                                            "no interval-hours factor (authors' result files)",
            "risk": "daily revenue (AUD) by NEM day of the interval's start: mean, its 10th "
                    "percentile, worst and best day, share of days that lost money; "
                    "bought_above_tenth_cap_share: intervals charging at a clearing price "
                    "above a tenth of the cap in force / intervals; sold_below_zero_share: "
                    "intervals generating at a negative price / intervals",
        },
        "versions": package_versions(),
    }
    if extra:
        summary.update(extra)
    return summary


def daily_revenue(interval_end: list[str] | np.ndarray, revenue_aud: list[float] | np.ndarray,
                  interval_hours: float) -> tuple[np.ndarray, np.ndarray]:
    """Revenue (AUD) per NEM day of each interval's start: ``(days, AUD per day)``, the
    days in order."""
    start = (np.asarray(interval_end, dtype="datetime64[m]")
             - np.timedelta64(round(interval_hours * 60), "m"))
    days, index = np.unique(start.astype("datetime64[D]"), return_inverse=True)
    return days, np.bincount(index, weights=np.asarray(revenue_aud, float))


def risk(records: list[IntervalRecord], interval_hours: float,
         cap_aud_per_mwh: np.ndarray | None = None) -> dict[str, float | int | None]:
    """What an operator fears: the distribution of daily revenue and the trades that hurt
    (buying near the cap, selling below zero)."""
    return risk_of([r.interval_end for r in records], [r.revenue_aud for r in records],
                   [r.clearing_price_aud_per_mwh for r in records],
                   [r.dispatched_power_mw for r in records], interval_hours, cap_aud_per_mwh)


def risk_of(interval_end: Sequence[str], revenue_aud: Sequence[float],
            price_aud_per_mwh: Sequence[float], dispatched_power_mw: Sequence[float],
            interval_hours: float, cap_aud_per_mwh: Sequence[float] | np.ndarray | None = None
            ) -> dict[str, float | int | None]:
    """:func:`risk` of columns (one value per interval): the emulator's records and the
    feed's rows alike."""
    n = len(revenue_aud)
    if n == 0:
        return {}
    days, daily = daily_revenue(list(interval_end), list(revenue_aud), interval_hours)
    price = np.asarray(price_aud_per_mwh, float)
    mw = np.asarray(dispatched_power_mw, float)
    out: dict[str, float | int | None] = {
        "days": int(daily.size),
        "daily_revenue_mean_aud": float(daily.mean()),
        "daily_revenue_p10_aud": float(np.percentile(daily, 10)),
        "worst_day_aud": float(daily.min()),
        "worst_day": str(days[int(np.argmin(daily))]),
        "best_day_aud": float(daily.max()),
        "losing_days_share": float(np.mean(daily < 0)),
        "sold_below_zero_share": float(np.mean((mw > 0) & (price < 0))),
        "bought_above_tenth_cap_share": None,
    }
    if cap_aud_per_mwh is not None:
        cap = np.asarray(cap_aud_per_mwh, float)[:n]
        out["bought_above_tenth_cap_share"] = float(np.mean((mw < 0) & (price > cap / 10)))
    return out


def write_summary(path: Path, summary: dict[str, object]) -> None:
    atomic_write(path, lambda f: f.write(json.dumps(summary, indent=2) + "\n"))


def write_records(out_dir: Path, records: list[IntervalRecord], summary: dict[str, object]) -> None:
    """``intervals.csv`` and ``summary.json`` of one run, in ``out_dir`` (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_intervals_csv(out_dir / "intervals.csv", records)
    write_summary(out_dir / "summary.json", summary)
