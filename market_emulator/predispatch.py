"""AEMO's pre-dispatch on the feed: PUBLIC_PREDISPATCHIS reports in, the forecast known at
bid time out (``feed.forecast: predispatch``).

- :func:`runs_of_file` reads one report file (a zip of reports, or one CSV) with the
  project's MMS reader and the monthly table's own reader
  (:func:`~market_emulator.monthly.predispatch_runs`: the same columns by name,
  ``INTERVENTION = 0``, one row per key; the run's first period from PREDISPATCHSEQNO,
  which is all a report carries). A run is taken whole or not at all: a file cut short,
  a row that does not parse, a run whose periods are not every half-hour from its first,
  no REGION_PRICES table, or no row for the region, and the file is rejected with its
  reason (a run missing a period would move every later forecast onto the wrong
  half-hour).
- :class:`PredispatchBook` holds the runs received, drops a run received twice (and names
  it when its prices differ), and answers with the emulator's rule
  (:meth:`~market_emulator.monthly.Predispatch.forecast_for`): the latest run published
  at or before the interval's gate, its periods from the interval on.
- :class:`PredispatchForecaster` is the :class:`~market_emulator.forecast.Forecaster` the
  feed publishes: pre-dispatch where there is a run, and where there is none (a run
  missing, or the newest older than ``feed.predispatch_max_age_min``) the configured
  fallback forecaster, saying so in ``forecast_source`` and in the summary's counts.

Pre-dispatch forecasts half-hours: the feed takes it at ``data.resolution_min: 30`` only
(P5MIN, the five-minute pre-dispatch, is not read: no real file of it was available to
test against).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta

import numpy as np
import pandas as pd

from market_emulator.forecast import Forecaster
from market_emulator.mms import MmsFormatError, reports_from_bytes
from market_emulator.monthly import (
    MMS_KEYS,
    MonthlyTable,
    MonthlyTableError,
    Predispatch,
    predispatch_runs,
)

__all__ = ["FORECAST_PREFIX", "PredispatchBook", "PredispatchForecaster", "RunsOfFile",
           "runs_of_file"]

log = logging.getLogger(__name__)

FORECAST_PREFIX = "PUBLIC_PREDISPATCHIS_"
"""The pre-dispatch report's file names (NEMWEB ``Reports/Current/PredispatchIS_Reports``)."""


@dataclass(frozen=True)
class RunsOfFile:
    """What one pre-dispatch file gives for one region: its runs' rows (``run_end``,
    ``published``, ``period_end``, ``rrp_aud_per_mwh``), or why it gives none."""

    rows: pd.DataFrame | None
    rejected: str | None = None
    truncated: bool = False
    runs: Predispatch | None = None
    """The same rows as checked runs (each whole, its periods in order)."""


def runs_of_file(name: str, data: bytes, region: str,
                 limits: Callable[[datetime], tuple[float, float]] | None = None
                 ) -> RunsOfFile:
    """The region's pre-dispatch runs in one report file, checked as a whole; with
    ``limits`` (the floor and cap in force for the period ending at a time) every price
    within them."""
    try:
        reports = reports_from_bytes(name, data)
    except MmsFormatError as exc:
        return RunsOfFile(None, str(exc))
    parts = []
    for report in reports:
        if not report.complete:
            return RunsOfFile(None, f"{report.source}: truncated ({report.cut}): nothing of "
                              "it is used", truncated=True)
        if report.problems:
            p = report.problems[0]
            return RunsOfFile(None, f"{report.source} line {p.line}: {p.reason} (a run is "
                              "used whole or not at all)")
        try:
            t = report.table(MMS_KEYS["PREDISPATCHPRICE"])
        except KeyError as exc:
            return RunsOfFile(None, str(exc).strip('"'))
        frame = pd.DataFrame({c: t.column(c) for c in t.columns})
        try:
            runs = predispatch_runs(MonthlyTable("PREDISPATCHPRICE", frame,
                                                 {"name": report.source}))
        except MonthlyTableError as exc:
            return RunsOfFile(None, f"{exc} (a run is used whole or not at all)")
        parts.append(runs[runs["region"] == region])
    rows = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    if rows.empty:
        return RunsOfFile(None, f"{name}: no {region} pre-dispatch row in it")
    try:  # each run whole: every half-hour from its first, one publication time
        runs = Predispatch.from_rows(region, *(rows[c].to_numpy().astype("datetime64[s]")
                                               for c in ("run_end", "published", "period_end")),
                                     rows["rrp_aud_per_mwh"].to_numpy(float), name=name)
    except MonthlyTableError as exc:
        return RunsOfFile(None, f"{exc} (a run is used whole or not at all)")
    if limits is not None:
        for run_end, periods, prices in zip(runs.run_end, runs.period_end,
                                            runs.rrp_aud_per_mwh, strict=True):
            for end, price in zip(periods, prices, strict=True):
                floor, cap = limits(pd.Timestamp(end).to_pydatetime())
                if not floor <= price <= cap:
                    return RunsOfFile(None, f"{name}: run ending {run_end} ({region}): RRP "
                                      f"{price} $/MWh for the period ending {end} is outside "
                                      f"the floor and cap in force [{floor}, {cap}] (a run "
                                      "is used whole or not at all)")
    return RunsOfFile(rows[["run_end", "published", "period_end", "rrp_aud_per_mwh"]],
                      runs=runs)


@dataclass
class PredispatchBook:
    """The pre-dispatch runs of one region received so far."""

    region: str
    limits: Callable[[datetime], tuple[float, float]] | None = None
    """The floor and cap in force for the period ending at a time: a run with a price
    outside them is rejected (None: not checked)."""
    runs: dict[np.datetime64, tuple[np.datetime64, np.ndarray, np.ndarray, str]] = \
        field(default_factory=dict)
    """run end -> (published, period ends, prices, the file it came from)."""
    files_read: int = 0
    files_rejected: dict[str, str] = field(default_factory=dict)
    duplicate_runs: int = 0
    conflicts: list[str] = field(default_factory=list)
    """A run received again with other prices or another publication time: which was kept
    (the first) and which not."""
    _view: Predispatch | None = None

    def add_file(self, name: str, data: bytes) -> RunsOfFile:
        """One report file: its runs kept, or the file rejected with its reason."""
        got = runs_of_file(name, data, self.region, self.limits)
        self.files_read += 1
        if got.rows is None:
            self.files_rejected[name] = got.rejected or "rejected"
            log.warning("feed: pre-dispatch file rejected: %s", got.rejected)
            return got
        runs = got.runs
        assert runs is not None
        for key, pub, per, rrp in zip(runs.run_end, runs.published, runs.period_end,
                                      runs.rrp_aud_per_mwh, strict=True):
            if key in self.runs:
                self.duplicate_runs += 1
                kept = self.runs[key]
                if kept[0] != pub or kept[1].shape != per.shape or np.any(kept[1] != per) \
                        or np.any(kept[2] != rrp):
                    self.conflicts.append(f"run ending {key}: {kept[3]}'s (published "
                                          f"{kept[0]}) kept, it came first; {name}'s "
                                          f"(published {pub}) not")
                continue
            self.runs[key] = (pub, per, rrp, name)
            self._view = None
        return got

    def prune(self, before: np.datetime64) -> None:
        """Forget the runs whose last period ends before ``before`` (a live feed's book
        stays a day or two long)."""
        old = [k for k, v in self.runs.items() if v[1][-1] < before]
        for k in old:
            del self.runs[k]
        if old:
            self._view = None

    def view(self) -> Predispatch | None:
        """The runs as the emulator reads them (None before the first)."""
        if self._view is None and self.runs:
            keys = sorted(self.runs)
            # Ordered by publication (the gate rule searches it), as AEMO publishes them.
            keys.sort(key=lambda k: (self.runs[k][0], k))
            self._view = Predispatch(
                self.region, np.array(keys, dtype="datetime64[s]"),
                np.array([self.runs[k][0] for k in keys], dtype="datetime64[s]"),
                [self.runs[k][1] for k in keys], [self.runs[k][2] for k in keys])
        return self._view

    def forecast_for(self, gate: datetime, end: datetime, horizon: int, *,
                     max_age: timedelta) -> tuple[np.ndarray, np.datetime64] | str:
        """(prices, the run's end) known at ``gate`` for the interval ending ``end`` and
        after, or why there is none (the newest run older than ``max_age`` counts as
        none)."""
        view = self.view()
        if view is None:
            return "no pre-dispatch run received yet"
        got = view.forecast_for(np.datetime64(gate, "s"), np.datetime64(end, "s"), horizon)
        if isinstance(got, str):
            return got
        r, prices = got
        age = np.datetime64(gate, "s") - view.published[r]
        if age > np.timedelta64(max_age):
            return (f"the newest run published by {gate:%Y-%m-%d %H:%M} (ending "
                    f"{view.run_end[r]}) is {int(age // np.timedelta64(1, 'm'))} minutes "
                    f"old (feed.predispatch_max_age_min {max_age.total_seconds() / 60:g})")
        return prices, view.run_end[r]

    def figures(self) -> dict[str, object]:
        return {"files_read": self.files_read, "files_rejected": dict(self.files_rejected),
                "runs": len(self.runs), "duplicate_runs": self.duplicate_runs,
                "conflicts": len(self.conflicts), "conflicts_named": self.conflicts[:100]}


@dataclass
class PredispatchForecaster:
    """Pre-dispatch where there is a run, the fallback forecaster where there is none.

    ``observe`` feeds the fallback (it keeps learning from the stream, so it is ready when
    a run is missing); the price forecast is the run's periods from the interval on (as
    many as the run has, up to the horizon: the planners take a shorter horizon); the
    demand forecast is ``demand_of_price`` of it when given (the fleet shape's MW at each
    forecast price, as the emulator's pre-dispatch: ``feed.demand: shape``), else the
    fallback's demand forecast over the same periods (pre-dispatch's REGION_PRICES has no
    demand)."""

    book: PredispatchBook
    fallback: Forecaster
    end_of: Callable[[int], datetime]
    """Interval ``t``'s end (NEM time)."""
    step: timedelta
    max_age: timedelta
    demand_of_price: Callable[[np.ndarray], np.ndarray] | None = None
    name: str = "predispatch"
    fallbacks: int = 0
    fallback_reasons: list[str] = field(default_factory=list)
    """The first 100 reasons (interval end: why), in order."""
    _falling_back: bool = False

    @property
    def history(self):
        return self.fallback.history

    def observe(self, t: int, price_aud_per_mwh: float, demand_mw: float) -> None:
        self.fallback.observe(t, price_aud_per_mwh, demand_mw)

    def forecast(self, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray, str]:
        end = self.end_of(t)
        got = self.book.forecast_for(end - self.step, end, horizon, max_age=self.max_age)
        if isinstance(got, str):
            self.fallbacks += 1
            if len(self.fallback_reasons) < 100:
                self.fallback_reasons.append(f"{end.isoformat()}: {got}")
            if not self._falling_back:
                log.warning("feed: no pre-dispatch for the interval ending %s (%s): the "
                            "%s forecast is published until a run comes", end, got,
                            self.fallback.name)
            self._falling_back = True
            price, demand, how = self.fallback.forecast(t, horizon)
            return price, demand, f"{how} (no pre-dispatch run)"
        if self._falling_back:
            log.info("feed: pre-dispatch again from the interval ending %s", end)
        self._falling_back = False
        price = np.asarray(got[0], float).copy()
        if self.demand_of_price is not None:
            demand = np.asarray(self.demand_of_price(price), float)
        else:
            demand = self.fallback.forecast(t, price.size)[1][:price.size]
        return price, demand, "predispatch"

    def figures(self) -> dict[str, object]:
        return {**self.book.figures(), "fallback": self.fallback.name,
                "fallback_intervals": self.fallbacks,
                "fallback_reasons": self.fallback_reasons,
                "max_age_min": self.max_age.total_seconds() / 60}
