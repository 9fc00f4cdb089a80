"""The feed adapter (``pricemaker feed``): the real market, on the emulator's keys.

To the bidder this is the emulator: the same MarketState, Telemetry, Clearing, Dispatch
and MarketStatus on the same keys, the same bid rule and rejections (the emulator's
:class:`~market_emulator.gate.BidGate`). What differs is where prices come from, and
that AEMO accepts no bids from us:

- prices and demand are AEMO's, read from reports (:mod:`market_emulator.nemweb`: a
  NEMWEB directory polled live, or a directory of archived reports replayed);
- the forecast in MarketState is made from the stream itself by ``feed.forecast``, one
  of the emulator's forecasters known at bid time (:mod:`market_emulator.forecast`:
  seasonal naive by default, persistence while it has too little history;
  ``forecast_source`` says which); the first interval is observed only;
- the bid is settled in shadow (:func:`~market_emulator.feed.shadow_settle`) and a
  shadow plant follows the shadow dispatch and publishes Telemetry.

Pacing. Replay from a directory: the services clock (lockstep: as fast as the bidder
answers; real time: interval length / speed). Live: the state of the next interval is
published as soon as the last report is in, and its gate stays open until that
interval's own report arrives (a report already in hand, when catching up, is gated
like lockstep).

Restart: ``feed-state.json`` in the output directory holds the last settled interval,
the interval-id origin and the plant's state of energy, written after every interval; a
restarted adapter resumes from it and never publishes an interval twice (it also
appends to ``intervals.csv``).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import queue
import shutil
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from foundation.config import ScenarioConfig
from gateway.keys import Keys
from gateway.messages import (
    Bid,
    Clearing,
    Dispatch,
    ErrorReport,
    MarketState,
    Telemetry,
    encode,
)
from gateway.session import QOS, ZenohConfig
from market_emulator.aemo_bids import AemoBidWriter, BidUnits
from market_emulator.feed import FeedInterval, IntervalSequencer, intervals_of_file
from market_emulator.forecast import Forecaster
from market_emulator.gate import LATE_MOST_S, LATE_QUIET_S, BidGate
from market_emulator.nemweb import FetchError, ReportSource
from market_emulator.predispatch import PredispatchBook, PredispatchForecaster
from market_emulator.publisher import MarketPublisher, market_zenoh, open_market_session
from market_emulator.service import new_epoch
from market_emulator.shadow import COLUMNS, ShadowMarket, record_figures

__all__ = ["FeedService", "FeedStateError", "FeedSummary", "STATE_FILE", "load_feed_state"]

log = logging.getLogger(__name__)

STATE_FILE = "feed-state.json"
_END = object()


NEM_TIME = timedelta(hours=10)
"""NEM time is UTC+10 all year (the state file's times are NEM time, without a zone)."""


class FeedStateError(ValueError):
    """A feed-state.json that cannot be resumed from (the text says why and what to do)."""


def load_feed_state(path: Path, battery, *, now: datetime) -> dict | None:
    """``feed-state.json`` read and checked before anything is published: a JSON object
    with the first and last settled intervals' ends (NEM time, the last not after
    ``now`` plus a day, the first not after the last), a finite state of energy within
    the battery's limits and a finite revenue; each count a whole number >= 0. None when
    there is no file; :class:`FeedStateError` naming the first problem otherwise."""
    if not path.exists():
        return None
    fix = "; move it away to start afresh"
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise FeedStateError(f"{path}: unreadable feed state ({exc}){fix}") from exc
    if not isinstance(state, dict):
        raise FeedStateError(f"{path}: the feed state is not a JSON object{fix}")
    for key, kind in (("first_end", str), ("last_end", str), ("soe_mwh", (int, float)),
                      ("shadow_revenue_aud", (int, float))):
        if not isinstance(state.get(key), kind) or isinstance(state.get(key), bool):
            raise FeedStateError(f"{path}: {key} is missing or not a "
                                 f"{'time' if kind is str else 'number'}{fix}")
    try:
        first, last = (datetime.fromisoformat(state[k]) for k in ("first_end", "last_end"))
    except ValueError as exc:
        raise FeedStateError(f"{path}: {exc}{fix}") from exc
    if first.tzinfo is not None or last.tzinfo is not None:
        raise FeedStateError(f"{path}: the interval ends carry a zone; they are NEM time{fix}")
    if first > last:
        raise FeedStateError(f"{path}: first_end {first} is after last_end {last}{fix}")
    if last > now + timedelta(days=1):
        raise FeedStateError(f"{path}: last_end {last} is in the future (now "
                             f"{now:%Y-%m-%d %H:%M} NEM time){fix}")
    soe = float(state["soe_mwh"])
    lo, hi = battery.soe_min_mwh, battery.energy_capacity_mwh
    if not (math.isfinite(soe) and lo - 1e-6 <= soe <= hi + 1e-6):
        raise FeedStateError(f"{path}: soe_mwh {state['soe_mwh']} is outside the battery's "
                             f"[{lo}, {hi}] MWh{fix}")
    if not math.isfinite(float(state["shadow_revenue_aud"])):
        raise FeedStateError(f"{path}: shadow_revenue_aud is not finite{fix}")
    for key in ("intervals", "cleared", "bids"):
        v = state.get(key, 0)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise FeedStateError(f"{path}: {key} {v!r} is not a whole number >= 0{fix}")
    return state


@dataclass
class FeedSummary:
    intervals: int = 0
    observed_only: int = 0
    shadow_revenue_aud: float = 0.0
    cleared: int = 0
    bids: int = 0
    gaps: list = field(default_factory=list)
    duplicates: int = 0
    conflicts: list = field(default_factory=list)
    """Second rows for an interval with other values: which was used and which not."""
    late: int = 0
    filled: int = 0
    rows_rejected: Counter = field(default_factory=Counter)
    files_read: int = 0
    files_rejected: dict = field(default_factory=dict)
    resumed_from: str | None = None


class FeedService:
    """Reports in, gateway messages out, bids settled in shadow.

    The market's side of the session is the emulator's (:class:`MarketPublisher`, the
    :class:`BidGate`), composed here. :meth:`run` in phases: :meth:`_restore` (the state
    file), then per interval :meth:`_open_gate` (MarketState and Telemetry out),
    :meth:`_collect` (the bid, paced as the source allows), and :meth:`_settle_interval`
    (the shadow settlement, its Dispatch, its row and the state file) or :meth:`_gap`."""

    def __init__(self, config: ScenarioConfig, source: ReportSource, out_dir: Path, *,
                 live: bool, region: str | None = None, zenoh: ZenohConfig | None = None,
                 stop: threading.Event | None = None, max_intervals: int | None = None,
                 poll_s: float | None = None,
                 on_interval: Callable[[dict, float, str], None] | None = None,
                 forecast_source: ReportSource | None = None) -> None:
        self.config = config
        svc = config.services
        self.zenoh = market_zenoh(zenoh or svc.zenoh)
        self.keys = Keys(svc.prefix, svc.market_id)
        self.agent_id = svc.agent_id
        self.clock_cfg = svc.clock
        self.epoch = new_epoch()
        self.stop = stop or threading.Event()
        self._now = time.monotonic
        self._wall = time.time
        self.gate = BidGate(config, self.keys, self.epoch, clock=self._now, stop=self.stop)
        self.source = source
        self.out_dir = Path(out_dir)
        self.live = live
        self.region = region or config.data.region
        self.resolution_min = config.data.resolution_min
        self.hours = self.resolution_min / 60.0
        self.step = timedelta(minutes=self.resolution_min)
        self.steps_per_day = 24 * 60 // self.resolution_min
        self.max_intervals = max_intervals
        self.poll_s = poll_s if poll_s is not None else config.feed.poll_s
        self.feed_cfg = config.feed
        self.on_interval = on_interval
        """Called with each settled row, the running shadow revenue and any warning (the
        command line's trader's terminal)."""
        self.summary = FeedSummary()
        self._incoming: queue.Queue = queue.Queue(maxsize=64)
        self._source_errors: Counter = Counter()
        self._controllers: Counter = Counter()
        """Bids by controller name (``BidInfo.controller``), for summary.json."""
        self.shadow = ShadowMarket(config, market_id=self.keys.market_id,
                                   agent_id=self.agent_id, epoch=self.epoch)
        self._lockstep = self.clock_cfg.mode == "lockstep"
        self.forecast_source = forecast_source
        """``feed.forecast: predispatch``: where the PUBLIC_PREDISPATCHIS reports come from
        (a replay reads them all before the first gate, since the gate rule never lets a
        run published later count; live, they are polled as each gate opens)."""
        self.book: PredispatchBook | None = None
        self._fc: Forecaster | None = None  # made once the first interval's end is known
        if config.feed.forecast == "predispatch":
            if forecast_source is None:
                raise ValueError("feed.forecast: predispatch needs a source of "
                                 "PUBLIC_PREDISPATCHIS reports")
            self.book = PredispatchBook(self.region, limits=self.shadow.limits)

    # ------------------------------------------------------------ the source thread
    def _read_source(self) -> None:
        """Fetch and parse reports, hand their intervals to the loop (bounded queue:
        reading never runs far ahead of publishing)."""
        try:
            while not self.stop.is_set():
                files = self._poll(self.source, "source", "feed source")
                for name, data in files:
                    self._put(self._parse(name, data))
                if not files:
                    if not self.live:
                        break  # a directory has given everything it has
                    self.stop.wait(self.poll_s)
        finally:
            self._put(_END)

    def _poll(self, source, key: str, label: str) -> list[tuple[str, bytes]]:
        """The files ``source`` has now; a failed fetch is logged and counted under
        ``key`` (the next poll tries again), and gives none."""
        try:
            return source.poll()
        except FetchError as exc:
            log.warning("%s: %s", label, exc)
            self._source_errors[key] += 1
            return []

    def _put(self, item) -> None:
        while not self.stop.is_set():
            try:
                self._incoming.put(item, timeout=0.2)
                return
            except queue.Full:
                continue

    def _parse(self, name: str, data: bytes) -> tuple[str, list[FeedInterval], list]:
        """A file's intervals and what was rejected (:func:`intervals_of_file`). A
        truncated file publishes nothing: it is kept aside, and read again if its source
        can fetch it again."""
        got = intervals_of_file(name, data, self.region, self.resolution_min,
                                self.shadow.limits, demand_of_price=self.shadow.demand)
        if got.truncated and self.source.retry(name):
            return name, [], [(kind, why + "; kept aside, fetched again")
                              for kind, why in got.rejected]
        return name, got.items, got.rejected

    def _poll_forecasts(self, end: datetime | None = None) -> None:
        """The pre-dispatch report files not read yet into the book (a truncated one is
        fetched again if its source can): a replay's all at once before the first gate,
        live the runs published since the last gate as interval ``end``'s opens (one
        listing, in the loop, so every run published before the gate is in the book when
        the forecast is made; runs over a day old are then forgotten)."""
        assert self.book is not None and self.forecast_source is not None
        files = self._poll(self.forecast_source, "forecast_source", "feed pre-dispatch source")
        for name, data in files:
            got = self.book.add_file(name, data)
            if got.truncated and self.forecast_source.retry(name):
                self.book.files_rejected[name] += "; kept aside, fetched again"
        if end is not None:
            self.book.prune(np.datetime64(end - timedelta(days=1), "s"))

    def forecast_reports(self) -> dict[str, object] | None:
        """``summary.json``'s ``forecast_reports`` (None: no pre-dispatch)."""
        if isinstance(self._fc, PredispatchForecaster):
            return self._fc.figures()
        return self.book.figures() if self.book is not None else None

    # ------------------------------------------------------------ state file
    def _load_state(self) -> dict | None:
        """The state file, checked (:func:`load_feed_state`); None: none yet."""
        return load_feed_state(self.out_dir / STATE_FILE, self.config.battery,
                               now=datetime.fromtimestamp(self._wall(), UTC).replace(tzinfo=None)
                               + NEM_TIME)

    @staticmethod
    def _reconcile(state: dict, csv_path: Path) -> dict:
        """The state file, brought up to date with intervals.csv, which is the record: a
        kill between writing an interval's row and saving the state leaves the row (and
        the interval's Dispatch already published) ahead of the state. Such rows count
        as settled, so the interval is not published or written twice; a row cut short by
        the kill is not settled and is removed."""
        if not csv_path.exists():
            return state
        data = csv_path.read_bytes()
        if data and not data.endswith(b"\n"):
            with csv_path.open("r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)
            log.warning("feed: %s ended in a row cut short; removed", csv_path)
        with csv_path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        last = datetime.fromisoformat(state["last_end"])
        state = dict(state)
        for r in rows:
            if datetime.fromisoformat(r["interval_end"]) <= last:
                continue
            log.warning("feed: interval %s is in %s but not in the state: taken as settled",
                        r["interval_end"], csv_path.name)
            state["last_end"] = r["interval_end"]
            state["soe_mwh"] = float(r["soe_mwh"])
            state["shadow_revenue_aud"] = float(state["shadow_revenue_aud"]) + \
                float(r["shadow_revenue_aud"])
            state["intervals"] = int(state.get("intervals", 0)) + 1
            state["cleared"] = int(state.get("cleared", 0)) + \
                (float(r["shadow_dispatched_power_mw"]) != 0.0)
            state["bids"] = int(state.get("bids", 0)) + (r["bid_price_aud_per_mwh"] != "")
        return state

    def _save_state(self, state: dict) -> None:
        path = self.out_dir / STATE_FILE
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        os.replace(tmp, path)

    # ------------------------------------------------------------ run
    def run(self) -> FeedSummary:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        state = self._restore()
        f = self.feed_cfg
        if state is None:  # a fresh run: an earlier run's bids are not this one's
            shutil.rmtree(self.out_dir / "aemo_bids", ignore_errors=True)
        self._aemo = AemoBidWriter(
            self.out_dir, BidUnits(f.duid_generation, f.duid_load, f.participant_id),
            max_power_mw=max(self.config.battery.max_discharge_mw,
                             self.config.battery.max_charge_mw),
            resolution_min=self.resolution_min) if f.aemo_bids else None
        settled_before = self.summary.intervals  # --max-intervals counts this process's
        self._seq = IntervalSequencer(self.resolution_min,
                                      max_fill_intervals=self.feed_cfg.max_fill_intervals,
                                      last_published=self._last)
        self._fc: Forecaster | None = None  # made once the first interval's end is known
        self._ready: deque[FeedInterval] = deque()
        self._ended = False
        csv_path = self.out_dir / "intervals.csv"
        new_csv = not csv_path.exists() or state is None
        csv_file = csv_path.open("w" if new_csv else "a", newline="")
        self._writer = csv.DictWriter(csv_file, fieldnames=COLUMNS)
        if new_csv:
            self._writer.writeheader()
        self._csv_file = csv_file
        if self.book is not None and not self.live:
            self._poll_forecasts()  # the whole archive: the gate rule counts each in time
        reader = threading.Thread(target=self._read_source, name="feed-source", daemon=True)
        reader.start()
        self._window_s = self.hours * 3600.0 / self.clock_cfg.speed
        started = time.perf_counter()
        with open_market_session(self.zenoh) as session, MarketPublisher(
                session, self.keys, self.agent_id, self.epoch, self.gate, self._now,
                merit_order=False) as market:
            self._market = market
            self._next_t = 0
            if state is not None:
                self._next_t = self._interval_id(self._last) + 1  # type: ignore[arg-type]
                self._fc = self.shadow.forecaster(self._first_end, self.book)  # type: ignore[arg-type]
                self._warm(self._fc, csv_path)
            if self.feed_cfg.impact_aud_per_mwh_per_mw == 0:
                log.warning("feed: bids are settled as a price-taker at the published price "
                            "(feed.impact_aud_per_mwh_per_mw 0): as if the battery moved the "
                            "price by nothing; docs/feed.md gives an estimate")
            self._status("waiting")
            if self.clock_cfg.start_timeout_s > 0:
                self.gate.wait_for_bidder(self.clock_cfg.start_timeout_s)
            self._status("running")
            self._t0 = self._now()
            self._published = 0
            while not self.stop.is_set():
                if self.max_intervals is not None and \
                        self.summary.intervals - settled_before >= self.max_intervals:
                    break
                if not self._step(session):
                    break
            market.publish("telemetry", self._telemetry(self._next_t - 1))
            market.recaps.flush()
            self._status("finished" if not self.stop.is_set() else "failed")
            self.gate.drain_late(session, self._next_t, quiet_s=LATE_QUIET_S,
                                 most_s=LATE_MOST_S)
        self.stop.set()  # the source thread ends with us
        csv_file.close()
        wall = time.perf_counter() - started
        st_ = self._seq.stats
        self.summary.gaps, self.summary.duplicates = st_.gaps, st_.duplicates
        self.summary.conflicts = list(st_.conflicts)
        self.summary.late, self.summary.filled = st_.late, st_.filled
        self.summary.shadow_revenue_aud = self.shadow.revenue_aud
        if self._aemo is not None:
            self._aemo.finish()
        self._write_summary(wall, self.shadow.revenue_aud)
        return self.summary

    def _step(self, session) -> bool:
        """One pass of the loop: wait for reports, observe the first interval, or publish,
        collect and settle the next one. False: the feed has ended."""
        ready = self._ready
        if not ready:
            if self._ended:
                return False
            self._take(0.5)
            return True
        if self._first_end is None:
            self._first_end = ready[0].interval_end
        if self._fc is None:
            self._fc = self.shadow.forecaster(self._first_end, self.book)
        if not self._fc.history.ready:
            self._observe_first(ready.popleft())
            return True
        t = self._next_t
        end = self._first_end + t * self.step  # this interval's end
        st, tel = self._open_gate(t, end)
        timed = self.gate.state_to_bid_s
        n_timed = len(timed)
        bid = self._collect(session, t, end)
        self._published += 1
        if not ready:
            self._take(0.0 if self.live else 5.0)
        bid_ms = timed[-1] * 1e3 if len(timed) > n_timed and bid is not None else None
        if not ready or ready[0].interval_end > end:
            # No report for this interval (a gap, or the feed ended): nothing settles.
            self._gap(session, st, bid, t, end)
            if ready:
                self._next_t = self._interval_id(ready[0].interval_end)
            elif self._ended:
                return False
            return True
        self._settle_interval(st, tel, bid, ready.popleft(), t, bid_ms)
        if not self._lockstep and not self.live:
            pause = self._t0 + self._published * self._window_s - self._now()
            if pause > 0:
                self.stop.wait(pause)
        return True

    # ------------------------------------------------------------ phases
    def _restore(self) -> dict | None:
        """The state file (brought up to date with intervals.csv), and the plant, the
        interval-id origin and the counts it holds; None: a fresh start."""
        state = self._load_state()
        if state is not None:
            state = self._reconcile(state, self.out_dir / "intervals.csv")
        self._plant = self.shadow.plant
        self._first_end: datetime | None = None
        self._last: datetime | None = None
        if state is not None:
            self._first_end = datetime.fromisoformat(state["first_end"])
            self._last = datetime.fromisoformat(state["last_end"])
            self._plant.soe_mwh = float(state["soe_mwh"])
            self.shadow.revenue_aud = float(state["shadow_revenue_aud"])
            self.summary.resumed_from = state["last_end"]
            # The counts cover the whole intervals.csv, not just this process's part.
            for name in ("intervals", "cleared", "bids"):
                setattr(self.summary, name, int(state.get(name, 0)))
            log.info("feed: resuming after %s (state of energy %.3f MWh)", self._last,
                     self._plant.soe_mwh)
        return state

    def _take(self, block_s: float) -> None:
        """Move what the source has read into the ready intervals (waiting up to
        ``block_s``)."""
        deadline = time.monotonic() + block_s
        while True:
            try:
                item = self._incoming.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return
            if item is _END:
                self._ended = True
                self._ready.extend(self._seq.pop())
                return
            name, items, rejected = item
            self.summary.files_read += 1
            for kind, reason in rejected:
                self.summary.rows_rejected[kind] += 1
                if kind == "file":
                    self.summary.files_rejected[name] = reason
                log.warning("feed: rejected %s: %s", kind, reason)
            known = len(self._seq.stats.conflicts)
            self._seq.push(items)
            for conflict in self._seq.stats.conflicts[known:]:
                log.warning("feed: two rows for interval %s", conflict)
            self._ready.extend(self._seq.pop())
            if block_s == 0 or self._ready:
                return

    def _interval_id(self, end: datetime) -> int:
        return round((end - self._first_end) / self.step)  # type: ignore[operator]

    def _status(self, status: str) -> None:
        # A feed has no known end: the intervals settled so far.
        self._market.status(status, self._next_t, self.summary.intervals, open_ended=True)

    def _telemetry(self, t_applied: int) -> Telemetry:
        return self.shadow.telemetry(t_applied)

    def _observe_first(self, it: FeedInterval) -> None:
        """The first interval: nothing to forecast from yet; observed only."""
        t = self._interval_id(it.interval_end)
        self._fc.observe(t, it.price_aud_per_mwh, it.demand_mw)  # type: ignore[union-attr]
        self.summary.observed_only += 1
        self._market.recaps.add(None, self._clearing(it, t, None))
        self._last = it.interval_end
        self._next_t = t + 1

    def _open_gate(self, t: int, end: datetime) -> tuple[MarketState, Telemetry]:
        """Interval ``t``'s Telemetry and MarketState (the forecast made from the stream so
        far) out, its gate open."""
        assert self._fc is not None
        if self.live and self.book is not None:
            self._poll_forecasts(end)
        st, tel = self.shadow.open(
            t, end, self._fc,
            gate_closure_unix_s=None if self._lockstep or self.live else
            self._wall() + max(0.0, self._t0 + (self._published + 1) * self._window_s
                               - self._now()))
        self._market.publish("telemetry", tel)
        self._market.publish("state", st)
        self.gate.open(st, tel, self.hours)
        return st, tel

    def _collect(self, session, t: int, end: datetime) -> Bid | None:
        """The bid that counts for interval ``t``. At the live edge bids are taken until the
        interval's report arrives; a report already in hand (replay, or catching up) is
        gated like lockstep, or by the real-time window."""
        ready = self._ready
        have = bool(ready) and ready[0].interval_end <= end
        if self.live and not have:
            def arrived() -> bool:
                self._take(0.0)
                return bool(ready) and ready[0].interval_end >= end or self._ended
            return self.gate.collect(session, t, self._now() + self.feed_cfg.live_gate_s,
                                     False, until=arrived)
        if self._lockstep or self.live:
            return self.gate.collect(session, t, self._now() + self.clock_cfg.gate_timeout_s,
                                     True)
        return self.gate.collect(session, t, self._t0 + (self._published + 1) * self._window_s,
                                 False)

    def _gap(self, session, st: MarketState, bid: Bid | None, t: int, end: datetime) -> None:
        """No price for interval ``t``: a Dispatch saying so, settled at nothing."""
        reason = "no price for this interval: missing from the feed"
        gap = Dispatch(
            market_id=self.keys.market_id, epoch=self.epoch, agent_id=self.agent_id,
            interval_id=t, dispatched_power_mw=0.0, clearing_price_aud_per_mwh=0.0,
            revenue_aud=0.0, accepted=False, reason=reason)
        self._market.publish("dispatch", gap)
        self._market.recap(st, bid, gap, self._telemetry(t))
        self._error(session, "gap", f"interval {t} ({end}) {reason}", t)

    def _settle_interval(self, st: MarketState, tel: Telemetry, bid: Bid | None,
                         it: FeedInterval, t: int, bid_ms: float | None) -> None:
        """Interval ``t`` settled in shadow at its published price: the plant follows, the
        Dispatch and Clearing go out, the row is written and the state file saved."""
        offer = None if bid is None or bid.abstain else bid
        self.summary.bids += offer is not None
        done = self.shadow.settle(st, tel, bid, it, t)
        if offer is not None:
            self._controllers[done.row["controller"] or "unnamed"] += 1
            if self._aemo is not None and done.refused is None:
                self._aemo.add(offer, it.interval_end,
                               floor_aud_per_mwh=st.price_floor_aud_per_mwh,
                               cap_aud_per_mwh=st.price_cap_aud_per_mwh)
        res, other = done.result, done.other
        self.summary.cleared += res.dispatched_power_mw != 0.0
        self.summary.intervals += 1
        self._fc.observe(t, it.price_aud_per_mwh, it.demand_mw)  # type: ignore[union-attr]
        clearing = self._clearing(it, t, bid_ms)
        settled = Dispatch(
            market_id=self.keys.market_id, epoch=self.epoch, agent_id=self.agent_id,
            interval_id=t, dispatched_power_mw=res.dispatched_power_mw,
            clearing_price_aud_per_mwh=res.settlement_price_aud_per_mwh,
            revenue_aud=res.revenue_aud, accepted=res.dispatched_power_mw != 0.0,
            reason=done.reason,
            shadow_dispatched_mw=other.dispatched_power_mw if other else None,
            shadow_revenue_aud=other.revenue_aud if other else None)
        self._market.publish("dispatch", settled)
        self._market.recap(st, bid, settled, self._telemetry(t), clearing)
        self._writer.writerow(done.row)
        self._csv_file.flush()
        if done.broke_limit:
            log.warning("interval %d: the bid broke a limit after the shield", t)
        if done.warning:
            log.warning("interval %d: %s", t, done.warning)
        if self.on_interval is not None:
            self.on_interval(done.row, self.shadow.revenue_aud, done.warning)
        self._last = it.interval_end
        self._next_t = t + 1
        self._save_state({"first_end": self._first_end.isoformat(),  # type: ignore[union-attr]
                          "last_end": self._last.isoformat(),
                          "soe_mwh": self._plant.soe_mwh,
                          "shadow_revenue_aud": self.shadow.revenue_aud,
                          "epoch": self.epoch, "intervals": self.summary.intervals,
                          "cleared": self.summary.cleared, "bids": self.summary.bids})

    # ------------------------------------------------------------ helpers
    def _warm(self, fc: Forecaster, csv_path: Path) -> None:
        """A resumed forecaster: what this adapter already settled (the last 60 days: what
        the learned forecaster may learn from; the others need a week at most)."""
        if not csv_path.exists():
            return  # nothing to warm from: the first interval is observed only again
        with csv_path.open(newline="") as f:
            rows = list(csv.DictReader(f))[-60 * self.steps_per_day:]
        for r in rows:
            fc.observe(int(r["interval_id"]), float(r["price_aud_per_mwh"]), float(r["demand_mw"]))
        if rows:  # the price the battery met last (with its estimated impact)
            self.shadow.last_price = float(rows[-1]["shadow_settlement_price_aud_per_mwh"])

    def _clearing(self, it: FeedInterval, t: int, bid_ms: float | None) -> Clearing:
        k = self.keys
        clearing = Clearing(
            market_id=k.market_id, epoch=self.epoch, interval_id=t,
            interval_end=it.interval_end.isoformat(),
            clearing_price_aud_per_mwh=it.price_aud_per_mwh, demand_mw=it.demand_mw,
            dispatched_total_mw=it.demand_mw, unserved_mw=0.0, state_to_bid_ms=bid_ms)
        self._market.publish("clearing", clearing)
        return clearing

    def _error(self, session, kind: str, reason: str, t: int | None) -> None:
        session.put(self.keys.error("_feed"), encode(ErrorReport(
            source_key=f"feed:{self.region}", kind=kind, reason=reason, interval_id=t,
            epoch=self.epoch)), **QOS["error"].publisher_kwargs())

    def _write_summary(self, wall_s: float, revenue: float) -> None:
        s = self.summary
        days = s.intervals * self.hours / 24.0
        out = {
            "source": "AEMO (real market feed)",
            "region": self.region,
            "resolution_min": self.resolution_min,
            "live": self.live,
            "accounting": "SHADOW settlement: AEMO accepted no bid; each bid is settled as a "
                          "price-taker at the published RRP" + (
                              f" with an estimated impact of "
                              f"{self.feed_cfg.impact_aud_per_mwh_per_mw} $/MWh per MW"
                              if self.feed_cfg.impact_aud_per_mwh_per_mw else "")
                          + "; revenue = settlement price x dispatched MW x interval hours",
            "intervals": s.intervals,
            "observed_only_intervals": s.observed_only,
            "shadow_revenue_aud": revenue,
            "shadow_revenue_per_day_aud": revenue / days if days > 0 else 0.0,
            "shadow_cleared_share": s.cleared / s.intervals if s.intervals else 0.0,
            "bids": s.bids,
            "controller": ", ".join(sorted(self._controllers)) or None,
            "controllers": dict(self._controllers),
            "uncleared": self.shadow.uncleared(),
            "load_rule": self.config.market.battery_load_rule,
            "demand": self.feed_cfg.demand,
            "forecast_reports": self.forecast_reports(),
            **record_figures(self._rows_on_record(), self.shadow),
            "aemo_bids": None if self._aemo is None else {
                "directory": str(self._aemo.dir), "offers": self._aemo.offers,
                "price_changes": self._aemo.price_changes,
                "note": "BIDDAYOFFER_D and BIDPEROFFER_D as AEMO's MMS tables; an offer "
                        "that changes its trading day's band prices (price_changes) is "
                        "one the NEM refuses as a rebid; nothing was submitted to AEMO"},
            "feed": {
                "files_read": s.files_read,
                "files_rejected": s.files_rejected,
                "rows_rejected": dict(s.rows_rejected),
                "duplicates": s.duplicates,
                "conflicts": len(s.conflicts),
                "conflicts_named": s.conflicts[:100],
                "late": s.late,
                "gaps": [{"after": a, "next": b, "missing_intervals": n} for a, b, n in s.gaps],
                "filled_intervals": s.filled,
                "source_errors": self._source_stats(),
                "resumed_from": s.resumed_from,
            },
            "service": {
                "epoch": self.epoch,
                **self.gate.counts(),
            },
            "wall_time_s": wall_s,
        }
        (self.out_dir / "summary.json").write_text(json.dumps(out, indent=2) + "\n")

    def _rows_on_record(self) -> list[dict]:
        """Every settled row of ``intervals.csv`` (a resumed run's too)."""
        path = self.out_dir / "intervals.csv"
        if not path.exists():
            return []
        with path.open(newline="") as f:
            return list(csv.DictReader(f))

    def _source_stats(self) -> dict:
        src = self.source
        out: dict[str, object] = dict(self._source_errors)
        for name in ("errors", "retries", "failed"):
            v = getattr(src, name, None)
            if v is not None:
                out[name] = dict(v) if isinstance(v, dict | Counter) else v
        return out
