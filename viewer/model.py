"""What the live view shows, computed from gateway messages: the pure core of the view.

:class:`ViewModel` takes the raw samples of the gateway keys (key, payload) and turns them
into rows of time series, one entity per message field, buffered until the sink takes
them (:meth:`ViewModel.take`). It never touches the network or Rerun, so it is tested
without either.

Entity paths mirror the Zenoh keys: the field ``clearing_price_aud_per_mwh`` of the
message on ``pm/market/emulated/clearing`` is the entity
``pm/market/emulated/clearing/clearing_price_aud_per_mwh``. A market's recaps
(``.../recap``: batches of intervals, each its state, bid, dispatch, telemetry and
clearing, and the last one's merit order) are drawn under those messages' own keys, as if
each had come on its key; they are read through :mod:`viewer.recap`, the fields drawn and
nothing else. Rows are buffered as columns (:class:`Series`), as Rerun takes them.
Derived series live under the key they are derived from
(``.../dispatch/<agent>/cumulative_revenue_aud/<label>``).
Every row is placed on two timelines: the market interval (``interval``, a sequence) and
NEM time (``nem_time``: the interval's end on the NEM's clock, UTC+10 all year). Rerun
shows timestamps in UTC, so ``nem_time`` holds the NEM wall-clock time *as if* it were
UTC: the axis then reads 00:00 at the NEM's midnight, as the reports and
``intervals.csv`` do.

Series that can explode (the learner's losses and TD error) also get a signed log
``sign(x) log10(1 + |x|)`` beside them, so one wild interval cannot flatten the panel;
liveliness is a state per service (``alive`` / ``gone``), not a number.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from typing import Literal

from gateway.keys import Keys
from gateway.messages import (
    BandBid,
    Bid,
    Clearing,
    Dispatch,
    ErrorReport,
    MarketState,
    MarketStatus,
    MeritOrder,
    PolicyPublished,
    ResponseCurve,
    Telemetry,
    TrainingMetrics,
    decode,
)
from viewer.recap import BandBidView, BatchView, decode_batch

__all__ = ["PRICE_RANGE", "price_range_for", "CurveSnapshot", "OfferSnapshot", "Series", "SeriesKind", "Snapshot", "TextRow", "ViewModel", "nem_time_ns",
           "signed_log10"]

log = logging.getLogger(__name__)

SeriesKind = Literal["line", "points", "state"]
NEM_TZ = timezone(timedelta(hours=10))
PRICE_RANGE = (-100.0, 500.0)
"""The price panel's range ($/MWh) on real prices (the history market, the feed): the
ordinary NEM prices of 2018 and 2021 (a spike to the cap, 14,000 $/MWh, is marked, not
drawn to scale). A market of fixed offers gets its own (:func:`price_range_for`)."""


def price_range_for(offer_prices_aud_per_mwh: Iterable[float]) -> tuple[float, float]:
    """The price panel's range for a market whose other players' offers are fixed: from
    the cheapest offer (or 0) to a tenth above the dearest; only a price set beyond the
    stack (unserved demand at the cap) falls outside. No offers: :data:`PRICE_RANGE`."""
    prices = [float(p) for p in offer_prices_aud_per_mwh]
    if not prices:
        return PRICE_RANGE
    lo, hi = min(0.0, min(prices)), max(prices)
    return lo, hi + 0.1 * max(hi - lo, 1.0)
LEARNING_SERIES = ("supervised_loss", "critic_loss", "actor_loss", "delta")
"""Learner metrics that also get a signed-log series (their raw values can span 1e-3 to
1e11 in one run)."""


def nem_time_ns(interval_end: str) -> int:
    """An interval end (ISO 8601, NEM time when it has no offset) as the NEM's wall-clock
    time written as if it were UTC, in nanoseconds (what the ``nem_time`` timeline shows)."""
    dt = datetime.fromisoformat(interval_end)
    if dt.tzinfo is not None:
        dt = dt.astimezone(NEM_TZ)
    wall = dt.replace(tzinfo=timezone.utc)
    return int(wall.timestamp()) * 1_000_000_000 + wall.microsecond * 1000


def signed_log10(x: float) -> float:
    """sign(x) log10(1 + |x|): 0 at 0, about the decade for large |x|, any sign."""
    return math.copysign(math.log10(1.0 + abs(x)), x)


@dataclass(slots=True)
class Series:
    """One entity's buffered rows, as columns (what Rerun's ``send_columns`` takes)."""

    ids: list[int] = field(default_factory=list)
    """Each row's interval."""
    values: list[float | str] = field(default_factory=list)
    """Each row's number, or a state's name (kind ``state``)."""

    def __len__(self) -> int:
        return len(self.ids)

    def rows(self) -> list[tuple[int, float | str]]:
        """(interval, value) per row."""
        return list(zip(self.ids, self.values, strict=True))


@dataclass(frozen=True)
class TextRow:
    path: str
    interval_id: int
    text: str
    level: str = "INFO"


@dataclass(frozen=True)
class Snapshot:
    """The latest merit order (logged once per flush: a bar chart per interval would cost
    more than the whole rest of the view)."""

    path: str
    order: MeritOrder


@dataclass(frozen=True)
class CurveSnapshot:
    """The bidder's latest learned merit order (drawn beside the true one)."""

    path: str
    curve: ResponseCurve


@dataclass(frozen=True)
class OfferSnapshot:
    """The curve (or NEM bands) the battery offered for one interval and where the market
    dispatched it (drawn once per flush, the newest interval whose dispatch came)."""

    path: str
    interval_id: int
    bands: BandBid | BandBidView
    dispatched_power_mw: float
    clearing_price_aud_per_mwh: float


@dataclass
class _Stream:
    """Gap accounting for one per-interval stream."""

    last: int | None = None


@dataclass
class ViewStats:
    samples: int = 0
    rejected: Counter = field(default_factory=Counter)
    """Samples that could not be decoded, by key kind."""
    missed: Counter = field(default_factory=Counter)
    """Intervals missing from a per-interval stream (dropped before the view read them)."""
    epochs: int = 0


class ViewModel:
    """The view's state: buffered rows, per-interval times, counters.

    ``label`` names the running controller in the cumulative-revenue series."""

    # Streams the market publishes once per interval: a hole in their interval ids is a
    # sample the view lost. (The merit order comes as the last of each recap batch.)
    _PER_INTERVAL = ("state", "clearing", "dispatch", "telemetry")

    def __init__(self, keys: Keys, *, agent_id: str = "battery", label: str = "running",
                 price_range: tuple[float, float] = PRICE_RANGE,
                 supervisor: str = "") -> None:
        self.keys = keys
        self.price_range = price_range
        """The price panel's fixed range ($/MWh): a price beyond it is marked at its edge
        and told in Events, so one spike does not flatten the ordinary range."""
        self.supervisor = supervisor
        """The running learner's supervisor, named on its revenue line ("" : none known)."""
        self._authority: dict[int, float | None] = {}
        """Per interval: the learner's k (its authority; 0: the supervisor's bid applied)."""
        self._supervisor_revenue = 0.0
        self._supervisor_known = True
        self._shadow_seen = False
        self.agent_id = agent_id
        self.label = label
        self.stats = ViewStats()
        self.epoch = ""
        self.finished = False
        self._rows: dict[str, Series] = {}
        self.kinds: dict[str, SeriesKind] = {}
        self._text: list[TextRow] = []
        self._snapshot: Snapshot | None = None
        self._curve: CurveSnapshot | None = None
        self._offers: dict[int, tuple[str, BandBid | BandBidView]] = {}
        """Band bids awaiting their dispatch, by interval (a few at most)."""
        self._offer: OfferSnapshot | None = None
        self._times: dict[int, int] = {}
        self._t0: tuple[int, int] | None = None  # (interval, ns) of the first state seen
        self._step_ns = 0
        self.latest_interval = 0
        self._streams: dict[str, _Stream] = defaultdict(_Stream)
        self._revenue: dict[str, float] = defaultdict(float)
        self._no_bid: Counter = Counter()
        self._errors: Counter = Counter()
        self._m = f"{keys.prefix}/market/{keys.market_id}"
        self._health_at: int | None = None
        self._alive: dict[str, set[str]] = defaultdict(set)
        self._first_clearing_seen = False
        """Per role, the ids whose liveliness token is up."""

    # ------------------------------------------------------------------ input
    def ingest(self, key: str, payload: bytes) -> None:
        """One sample of a gateway key; an undecodable one is counted and skipped."""
        self.stats.samples += 1
        kind = self._kind(key)
        try:
            if kind == "recap":  # intervals' messages, drawn as on their own keys
                self._recaps(decode_batch(payload))
            elif kind == "state":
                self._state(key, decode(payload, MarketState))
            elif kind == "clearing":
                self._clearing(key, decode(payload, Clearing))
            elif kind == "merit_order":
                self._merit(key, decode(payload, MeritOrder))
            elif kind == "status":
                self._status(key, decode(payload, MarketStatus))
            elif kind == "bid":
                self._bid(key, decode(payload, Bid))
            elif kind == "dispatch":
                self._dispatch(key, decode(payload, Dispatch))
            elif kind == "telemetry":
                self._telemetry(key, decode(payload, Telemetry))
            elif kind == "metrics":
                self._metrics(key, decode(payload, TrainingMetrics))
            elif kind == "policy_published":
                self._published(key, decode(payload, PolicyPublished))
            elif kind == "response":
                self._response(key, decode(payload, ResponseCurve))
            elif kind == "error":
                self._error(key, decode(payload, ErrorReport))
            else:
                self.stats.rejected["unknown_key"] += 1
        except ValueError as exc:  # MessageError, or a field that does not parse (a time)
            self.stats.rejected[kind] += 1
            log.debug("view: %s rejected: %s", key, exc)

    def _recaps(self, batch: BatchView) -> None:
        k = self.keys
        for r in batch.recaps:
            self._state(k.state, r.state)
            if r.bid is not None:
                self._bid(k.bid(r.bid.agent_id), r.bid)
            self._dispatch(k.dispatch(r.dispatch.agent_id), r.dispatch)
            self._telemetry(k.telemetry(r.telemetry.agent_id), r.telemetry)
        for c in batch.clearings:
            self._clearing(k.clearing, c)
        if bytes(batch.merit_order) != b"null":
            self._merit(k.merit_order, decode(batch.merit_order, MeritOrder))

    def alive(self, key: str, up: bool) -> None:
        """A liveliness token appeared (``up``) or went away: the state of its service
        (``<prefix>/alive/<role>``: emulator, bidder, trainer, view) changes."""
        parts = key.split("/")
        role, ident = (parts[-3], parts[-1]) if len(parts) >= 4 else (parts[-1], parts[-1])
        ids = self._alive[role]
        was = bool(ids)
        (ids.add if up else ids.discard)(ident)
        if bool(ids) != was or up:
            self._add(f"{self.keys.prefix}/alive/{role}", self.latest_interval,
                      "alive" if ids else "gone", "state")
        self._text.append(TextRow(f"{self.keys.prefix}/alive", self.latest_interval,
                                  f"{role} {ident} {'alive' if up else 'gone'}",
                                  "INFO" if up else "WARN"))

    def running(self, role: str) -> bool:
        """Whether any service of ``role`` holds its liveliness token now."""
        return bool(self._alive.get(role))

    def baseline(self, label: str, revenue_aud: Iterable[float]) -> None:
        """An earlier run's per-interval revenue (e.g. the MPC's), as a cumulative series
        beside the running controller's."""
        total = 0.0
        path = f"{self.keys.dispatch(self.agent_id)}/cumulative_revenue_aud/{label}"
        for t, r in enumerate(revenue_aud):
            total += float(r)
            self._add(path, t, total)

    # ------------------------------------------------------------------ output
    def time_ns(self, interval_id: int) -> int | None:
        """NEM time of an interval (None before any state told the view the clock)."""
        known = self._times.get(interval_id)
        if known is not None:
            return known
        if self._t0 is None:
            return None
        t0, ns0 = self._t0
        return ns0 + (interval_id - t0) * self._step_ns

    def take(self) -> tuple[dict[str, Series], list[TextRow], Snapshot | None]:
        """Everything buffered since the last take (rows that cannot be timed yet stay);
        the learned curve, if a new one came, is :meth:`take_curve`'s."""
        if self._t0 is None:
            text, self._text = self._text, []
            return {}, text, None
        self._add_health()
        rows, self._rows = self._rows, {}
        text, self._text = self._text, []
        snap, self._snapshot = self._snapshot, None
        return rows, text, snap

    def take_offer(self) -> OfferSnapshot | None:
        """The newest offer curve dispatched since the last take."""
        offer, self._offer = self._offer, None
        return offer

    def take_curve(self) -> CurveSnapshot | None:
        """The bidder's newest learned merit order since the last take."""
        curve, self._curve = self._curve, None
        return curve

    # ------------------------------------------------------------------ handlers
    def _kind(self, key: str) -> str:
        p, m = self.keys.prefix, self._m
        if key == self.keys.recap:
            return "recap"
        if key == self.keys.state:
            return "state"
        if key == self.keys.clearing:
            return "clearing"
        if key == self.keys.merit_order:
            return "merit_order"
        if key == self.keys.status:
            return "status"
        for name in ("bid", "dispatch", "error"):
            if key.startswith(f"{m}/{name}/"):
                return name
        parts = key.split("/")
        if key.startswith(f"{p}/asset/") and parts[-1] == "telemetry":
            return "telemetry"
        if key.startswith(f"{p}/agent/") and parts[-1] in ("metrics", "policy_published",
                                                                   "response"):
            return parts[-1]
        return "unknown"

    def _new_epoch(self, epoch: str) -> None:
        if epoch == self.epoch or not epoch:
            return
        if self.epoch:
            self._text.append(TextRow(f"{self._m}/status", self.latest_interval,
                                      f"new market epoch {epoch} (was {self.epoch})", "WARN"))
        self.epoch = epoch
        self.stats.epochs += 1
        self._streams.clear()
        self._revenue.clear()
        self._authority.clear()
        self._supervisor_revenue, self._shadow_seen = 0.0, False
        self._supervisor_known = True
        self._first_clearing_seen = False
        self._no_bid.clear()
        self.finished = False

    def _interval(self, key: str, kind: str, epoch: str, interval_id: int) -> None:
        self._new_epoch(epoch)
        if kind in self._PER_INTERVAL:
            s = self._streams[key]
            if s.last is not None and interval_id > s.last + 1:
                self.stats.missed[kind] += interval_id - s.last - 1
            if s.last is None or interval_id > s.last:
                s.last = interval_id
        self.latest_interval = max(self.latest_interval, interval_id)

    def _add(self, path: str, interval_id: int, value: float | str | None,
             kind: SeriesKind = "line") -> None:
        if value is None:
            return
        series = self._rows.get(path)
        if series is None:
            series = self._rows[path] = Series()
            self.kinds.setdefault(path, kind)
        series.ids.append(interval_id)
        series.values.append(value if kind == "state" else float(value))

    def _state(self, key: str, s: MarketState) -> None:
        ns = nem_time_ns(s.interval_end)
        self._interval(key, "state", s.epoch, s.interval_id)
        self._times[s.interval_id] = ns
        if self._t0 is None:
            self._t0 = (s.interval_id, ns)
        self._step_ns = int(round(s.interval_hours * 3600e9))
        if s.price_forecast_aud_per_mwh:
            self._add(f"{key}/price_forecast_aud_per_mwh", s.interval_id,
                      s.price_forecast_aud_per_mwh[0])
        if s.demand_forecast_mw:
            self._add(f"{key}/demand_forecast_mw", s.interval_id, s.demand_forecast_mw[0])

    def _clearing(self, key: str, c: Clearing) -> None:
        ns = nem_time_ns(c.interval_end)  # first: a bad time rejects the whole message
        self._interval(key, "clearing", c.epoch, c.interval_id)
        self._times.setdefault(c.interval_id, ns)
        t = c.interval_id
        self._add(f"{key}/clearing_price_aud_per_mwh", t, c.clearing_price_aud_per_mwh)
        lo, hi = self.price_range
        p = c.clearing_price_aud_per_mwh
        if not lo <= p <= hi:  # marked at the panel's edge, its value in Events
            self._add(f"{key}/beyond_panel_aud_per_mwh", t, min(max(p, lo), hi), "points")
            self._text.append(TextRow(f"{key}/spikes", t, f"clearing price {p:,.2f} $/MWh, "
                                      f"beyond the price panel's [{lo:g}, {hi:g}]", "WARN"))
        self._add(f"{key}/demand_mw", t, c.demand_mw)
        self._add(f"{key}/unserved_mw", t, c.unserved_mw)
        # The first clearing of an epoch times the services' start-up (the bidder waiting
        # for the trainer's first weights, say), not the loop: it would flatten the panel.
        if self._first_clearing_seen:
            self._add(f"{key}/state_to_bid_ms", t, c.state_to_bid_ms)
        self._first_clearing_seen = True

    def _merit(self, key: str, m: MeritOrder) -> None:
        self._interval(key, "merit_order", m.epoch, m.interval_id)
        self._snapshot = Snapshot(key, m)
        # The stack is drawn as a snapshot; the battery's share of the cleared MW is a series.
        self._add(f"{key}/battery_dispatched_mw", m.interval_id, m.battery_dispatched_mw)

    def _status(self, key: str, s: MarketStatus) -> None:
        self._new_epoch(s.epoch)
        self._text.append(TextRow(key, self.latest_interval,
                                  f"market {s.market_id} {s.status} (epoch {s.epoch}, next "
                                  f"interval {s.next_interval_id} of {s.intervals})",
                                  "ERROR" if s.status == "failed" else "INFO"))
        if s.status in ("finished", "failed"):
            self.finished = True

    def _bid(self, key: str, b: Bid) -> None:
        self._new_epoch(b.epoch)
        t = b.interval_id
        self.latest_interval = max(self.latest_interval, t)
        if not b.abstain:
            self._add(f"{key}/price_aud_per_mwh", t, b.price_aud_per_mwh)
            if b.bands is not None:
                self._offers[t] = (f"{key}/offer_curve", b.bands)
                if len(self._offers) > 64:  # a dispatch that never came
                    del self._offers[next(iter(self._offers))]
        self._add(f"{key}/power_mw", t, 0.0 if b.abstain else b.power_mw)
        i = b.info
        self._authority[t] = i.k if i is not None else None
        if len(self._authority) > 4096:  # only the intervals awaiting their dispatch matter
            del self._authority[next(iter(self._authority))]
        if i is None:
            return
        self._add(f"{key}/supervisor_bid_power_mw", t, i.supervisor_bid_power_mw)
        self._add(f"{key}/actor_bid_power_mw", t, i.actor_bid_power_mw)
        self._add(f"{key}/k", t, i.k)
        self._add(f"{key}/policy_version", t, i.policy_version)
        self._add(f"{key}/predicted_price_aud_per_mwh", t, i.predicted_price_aud_per_mwh)
        self._add(f"{key}/trust_score_aud", t, i.trust_score_aud)
        if i.shield_fired:
            self._add(f"{key}/shield_fired", t, b.power_mw, "points")
        if i.controller_failed:
            self._add(f"{key}/controller_failed", t, b.power_mw, "points")

    def _dispatch(self, key: str, d: Dispatch) -> None:
        self._interval(key, "dispatch", d.epoch, d.interval_id)
        t = d.interval_id
        self._add(f"{key}/dispatched_power_mw", t, d.dispatched_power_mw)
        self._add(f"{key}/revenue_aud", t, d.revenue_aud)
        self._revenue[key] += d.revenue_aud
        self._add(f"{key}/cumulative_revenue_aud/{self.label}", t, self._revenue[key])
        self._supervisor_line(key, d)
        if d.reason == "no bid":  # the gate closed without a valid bid from this agent
            self._no_bid[key] += 1
        self._add(f"{key}/intervals_without_bid", t, self._no_bid[key])
        offered = self._offers.pop(t, None)
        if offered is not None:
            self._offer = OfferSnapshot(offered[0], t, offered[1], d.dispatched_power_mw,
                                        d.clearing_price_aud_per_mwh)

    def _supervisor_line(self, key: str, d: Dispatch) -> None:
        """A learner's supervisor, on the same intervals: its revenue is the applied one
        where the learner had no say (k = 0: the supervisor's bid went in), else the
        market's shadow clearing of the supervisor's bid (what a learner with a say asks
        for). Drawn once the market has cleared a shadow bid, and only while every
        interval's is known."""
        k = self._authority.pop(d.interval_id, None)
        self._shadow_seen = self._shadow_seen or d.shadow_revenue_aud is not None
        if k is None or not self._supervisor_known:
            return  # not a learner (no k), or a gap in what is known
        if k == 0.0:
            self._supervisor_revenue += d.revenue_aud
        elif d.shadow_revenue_aud is not None:
            self._supervisor_revenue += d.shadow_revenue_aud
        else:
            self._supervisor_known = False  # not cleared in shadow: unknown from here
            return
        if self._shadow_seen:
            name = f"supervisor {self.supervisor}" if self.supervisor else "supervisor"
            self._add(f"{key}/cumulative_revenue_aud/{name.replace(' ', '_')}",
                      d.interval_id, self._supervisor_revenue)

    def _telemetry(self, key: str, m: Telemetry) -> None:
        if m.interval_id < 0:  # before the first interval: the initial state
            self._new_epoch(m.epoch)
            return
        self._interval(key, "telemetry", m.epoch, m.interval_id)
        t = m.interval_id
        self._add(f"{key}/soe_mwh", t, m.soe_mwh)
        self._add(f"{key}/soe_min_mwh", t, m.soe_min_mwh)
        self._add(f"{key}/soe_max_mwh", t, m.soe_max_mwh)

    def _metrics(self, key: str, m: TrainingMetrics) -> None:
        t = m.interval_id if m.interval_id is not None else self.latest_interval
        for name in ("supervised_loss", "critic_loss", "actor_loss", "delta", "value", "k",
                     "updates_per_s"):
            self._add(f"{key}/{name}", t, getattr(m, name))
        for name in LEARNING_SERIES:
            v = getattr(m, name)
            if v is not None and math.isfinite(v):
                self._add(f"{key}/signed_log10/{name}", t, signed_log10(v))
        self._add(f"{key}/version", t, m.version)

    def _published(self, key: str, p: PolicyPublished) -> None:
        # Points, over the bid's line of the version in use: both stay visible when equal.
        self._add(f"{key}/version", self.latest_interval, p.version, "points")

    def _response(self, key: str, c: ResponseCurve) -> None:
        self._new_epoch(c.epoch)
        self._curve = CurveSnapshot(key, c)
        self._add(f"{key}/points", c.interval_id, c.points)

    def _error(self, key: str, e: ErrorReport) -> None:
        t = e.interval_id if e.interval_id is not None else self.latest_interval
        self._errors[(key, e.kind)] += 1
        self._add(f"{key}/{e.kind}", t, self._errors[(key, e.kind)])
        self._text.append(TextRow(f"{key}/log", t, f"{e.kind}: {e.reason}", "WARN"))

    def _add_health(self) -> None:
        if self._health_at == self.latest_interval:
            return
        self._health_at = self.latest_interval
        base = f"{self.keys.prefix}/view/{self.label}"
        self._add(f"{base}/samples_missed", self.latest_interval, sum(self.stats.missed.values()))
        self._add(f"{base}/samples_rejected", self.latest_interval,
                  sum(self.stats.rejected.values()))
