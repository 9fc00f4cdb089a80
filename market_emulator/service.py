"""The emulator service: the market's clock, clearing and the battery plant, on Zenoh.

Inputs:  ``<p>/market/<m>/bid/*`` (Bid), liveliness of ``<p>/alive/bidder/<m>/*``.
Outputs: ``state``, ``status``, ``clearing``, ``dispatch/<agent>`` (market keys),
         ``<p>/asset/<agent>/telemetry``, ``error/<agent>`` (rejections); queryables on
         ``state`` and ``telemetry`` answer the latest of each (a bidder that missed a
         sample, or just started, asks).

Each interval: publish the plant's Telemetry (state of energy after the last interval),
then MarketState; collect bids until gate closure; clear; publish Clearing and Dispatch;
record the row. The rows and the summary are those of ``pricemaker simulate`` (the same
:func:`foundation.records.interval_record`), plus the service's counts. A bid that asks
for a shadow clearing (``BidInfo.shadow_*``: a learner's counterfactual) gets it in its
Dispatch: that second bid cleared alone on the same interval, never applied.

Bid rule (stated once): a bid counts if it decodes, its agent id is the key's and the
scenario's battery, it answers the current epoch and the interval whose gate is open,
and its sequence number is above every earlier valid one of this agent in the epoch.
Anything else is rejected with its reason on the sender's error key, counted in the
summary (``bids_rejected``), and has no effect. At most one bid per agent per interval
counts: the last valid one before gate closure (in lockstep the gate closes at the first
valid bid, since every live bidder has then bid). The market then applies its own rules
(price within floor and cap, a dispatch the plant can follow): a bid breaking them is
cleared as no bid and its Dispatch says why.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import msgspec
import numpy as np

from foundation.config import ScenarioConfig
from foundation.feasibility import check_bid
from foundation.records import IntervalRecord, interval_record, summarize
from gateway.keys import Keys
from gateway.messages import (
    Bid,
    Clearing,
    Dispatch,
    ErrorReport,
    MarketStatus,
    MeritOrder,
    MessageError,
    decode,
    encode,
)
from gateway.session import QOS, ZenohConfig, open_session
from market_emulator.env import MarketEnv
from market_emulator.scenario import Scenario, build_scenario

__all__ = ["EmulatorResult", "EmulatorService", "new_epoch"]

log = logging.getLogger(__name__)

_QUEUE_SIZE = 10_000


def new_epoch() -> str:
    """A fresh run id: unique across restarts and hosts."""
    return f"{int(time.time())}-{uuid.uuid4().hex[:8]}"


@dataclass
class EmulatorResult:
    scenario: Scenario
    records: list[IntervalRecord]
    summary: dict[str, object]
    complete: bool


@dataclass(frozen=True)
class _BidSample:
    key: str
    payload: bytes


@dataclass(frozen=True)
class _Alive:
    agent_id: str
    alive: bool


class EmulatorService:
    """One market (one battery) over one scenario. :meth:`run` blocks until done or stopped."""

    def __init__(self, config: ScenarioConfig, *, zenoh: ZenohConfig | None = None,
                 epoch: str | None = None, stop: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time):
        self.config = config
        svc = config.services
        self.zenoh = zenoh or svc.zenoh
        self.keys = Keys(svc.prefix, svc.market_id)
        self.agent_id = svc.agent_id
        self.clock_cfg = svc.clock
        self.epoch = epoch or new_epoch()
        self.stop = stop or threading.Event()
        self._now = clock
        self._wall = wall_clock
        self._inbox: queue.Queue[_BidSample | _Alive] = queue.Queue(_QUEUE_SIZE)
        self._alive: set[str] = set()
        self._latest: dict[str, bytes] = {}
        self._latest_lock = threading.Lock()
        self.rejected: Counter[str] = Counter()
        self.bids_received = 0
        self._last_sequence: dict[str, int] = {}
        self.gate_to_state_s: list[float] = []
        """Per interval after the first: from gate closure (the bid in) to the next state
        out: the emulator's own time per interval (clear, publish, record)."""
        self.state_to_bid_s: list[float] = []
        """Per interval with a valid bid: from publishing the state to receiving the bid."""
        self._closed_through = -1
        """Highest interval id whose gate has closed."""

    # ------------------------------------------------------------ zenoh callbacks
    # Short: hand the sample to the worker (the loop below), never work here.
    def _on_bid(self, sample) -> None:
        self._inbox.put(_BidSample(str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample) -> None:
        import zenoh

        agent = str(sample.key_expr).rsplit("/", 1)[-1]
        self._inbox.put(_Alive(agent, sample.kind == zenoh.SampleKind.PUT))

    def _on_query(self, query) -> None:
        key = str(query.key_expr)
        with self._latest_lock:
            payload = self._latest.get(key)
        if payload is not None:
            query.reply(key, payload)

    # ------------------------------------------------------------ bids
    def _reject(self, session, agent: str, key: str, kind: str, reason: str,
                interval_id: int | None = None) -> None:
        self.rejected[kind] += 1
        log.info("bid on %s rejected (%s): %s", key, kind, reason)
        report = ErrorReport(source_key=key, kind=kind, reason=reason,
                             interval_id=interval_id, epoch=self.epoch)
        session.put(self.keys.error(agent), encode(report), **QOS["error"].publisher_kwargs())

    def _validate(self, session, sample: _BidSample, open_interval: int) -> Bid | None:
        self.bids_received += 1
        key_agent = self.keys.agent_of_bid_key(sample.key) or "_unknown"
        try:
            bid = decode(sample.payload, Bid)
        except MessageError as exc:
            self._reject(session, key_agent, sample.key, "decode", str(exc))
            return None
        t = bid.interval_id
        if bid.agent_id != key_agent:
            self._reject(session, key_agent, sample.key, "agent_mismatch",
                         f"bid names agent {bid.agent_id!r} on the key of {key_agent!r}", t)
        elif bid.agent_id != self.agent_id:
            self._reject(session, key_agent, sample.key, "unknown_agent",
                         f"agent {bid.agent_id!r} has no battery in this market "
                         f"(it has {self.agent_id!r})", t)
        elif bid.epoch != self.epoch:
            self._reject(session, key_agent, sample.key, "wrong_epoch",
                         f"bid for epoch {bid.epoch!r}, the market runs {self.epoch!r}", t)
        elif t <= self._closed_through and t >= open_interval - 1:
            self._reject(session, key_agent, sample.key, "after_gate_closure",
                         f"interval {t} closed before this bid arrived", t)
        elif t < open_interval:
            self._reject(session, key_agent, sample.key, "past_interval",
                         f"bid for interval {t}, the gate is open for {open_interval}", t)
        elif t > open_interval:
            self._reject(session, key_agent, sample.key, "future_interval",
                         f"bid for interval {t}, the gate is open for {open_interval}", t)
        elif bid.sequence <= self._last_sequence.get(bid.agent_id, -1):
            last = self._last_sequence[bid.agent_id]
            kind = "repeated_sequence" if bid.sequence == last else "stale_sequence"
            self._reject(session, key_agent, sample.key, kind,
                         f"sequence {bid.sequence} is not above {last}, the last valid one", t)
        else:
            self._last_sequence[bid.agent_id] = bid.sequence
            return bid
        return None

    def _collect(self, session, t: int, deadline: float, lockstep: bool,
                 until: Callable[[], bool] | None = None) -> Bid | None:
        """Bids for interval ``t`` until the gate closes at ``deadline`` (monotonic), or
        as soon as ``until()`` is true (the feed: the interval's report has arrived)."""
        chosen: Bid | None = None
        while not self.stop.is_set():
            remaining = deadline - self._now()
            if remaining <= 0 or (until is not None and until()):
                break
            try:
                item = self._inbox.get(timeout=min(remaining, 0.1 if until is None else 0.02))
            except queue.Empty:
                continue
            if isinstance(item, _Alive):
                self._set_alive(item)
                continue
            bid = self._validate(session, item, t)
            if bid is not None:
                if chosen is None:
                    self.state_to_bid_s.append(self._now() - self._published_at)
                chosen = bid  # the last valid one before gate closure
                if lockstep:
                    break  # every live bidder (one battery) has bid
        self._closed_through = t
        return chosen

    def _set_alive(self, item: _Alive) -> None:
        was = item.agent_id in self._alive
        (self._alive.add if item.alive else self._alive.discard)(item.agent_id)
        if was != item.alive:
            log.info("bidder %s is %s", item.agent_id, "alive" if item.alive else "gone")

    def _drain_alive(self) -> None:
        """Apply liveliness changes queued so far (bids stay queued, in order)."""
        keep = []
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, _Alive):
                self._set_alive(item)
            else:
                keep.append(item)
        for item in keep:
            self._inbox.put(item)

    def _wait_for_bidder(self, timeout_s: float) -> bool:
        deadline = self._now() + timeout_s
        while not self.stop.is_set():
            self._drain_alive()
            if self.agent_id in self._alive:
                return True
            if self._now() >= deadline:
                return False
            time.sleep(0.02)
        return False

    # ------------------------------------------------------------ run
    def _join(self, session) -> tuple[dict[str, object], list]:
        """The market's side of a session: a publisher per market key, the bid and
        bidder-liveliness subscriptions, the queryables and the liveliness token (give
        the list to :meth:`_leave`)."""
        k, agent = self.keys, self.agent_id
        market = QOS["market"].publisher_kwargs()
        pubs = {name: session.declare_publisher(key, **market) for name, key in (
            ("state", k.state), ("status", k.status), ("clearing", k.clearing),
            ("dispatch", k.dispatch(agent)), ("telemetry", k.telemetry(agent)))}
        subs = [session.declare_subscriber(k.bids, self._on_bid),
                session.liveliness().declare_subscriber(k.alive_all("bidder"), self._on_alive,
                                                        history=True)]
        queryables = [session.declare_queryable(key, self._on_query)
                      for key in (k.state, k.telemetry(agent), k.status, k.dispatch(agent))]
        token = session.liveliness().declare_token(k.alive("emulator", k.market_id))
        return pubs, [token, *queryables, *subs]

    @staticmethod
    def _leave(declared: list) -> None:
        for d in declared:
            d.undeclare()

    def _publish(self, pub, key: str, message) -> None:
        payload = encode(message)
        with self._latest_lock:
            self._latest[key] = payload
        pub.put(payload)

    def run(self) -> EmulatorResult:
        cfg = self.config
        scenario = build_scenario(cfg)
        env = MarketEnv(scenario, market_id=self.keys.market_id, agent_id=self.agent_id)
        env.reset(seed=cfg.seed)
        k, agent = self.keys, self.agent_id
        lockstep = self.clock_cfg.mode == "lockstep"
        window_s = scenario.interval_hours * 3600.0 / self.clock_cfg.speed
        records: list[IntervalRecord] = []
        no_bid = 0
        started = time.perf_counter()
        log.info("emulator %s: epoch %s, %d intervals, %s clock", k.market_id, self.epoch,
                 scenario.n_intervals, self.clock_cfg.mode)
        with open_session(self.zenoh) as session:
            pubs, declared = self._join(session)
            pubs["merit_order"] = session.declare_publisher(k.merit_order,
                                                            **QOS["view"].publisher_kwargs())

            def status(s: str) -> None:
                self._publish(pubs["status"], k.status, MarketStatus(
                    market_id=k.market_id, epoch=self.epoch, status=s,
                    next_interval_id=env.interval_id, intervals=scenario.n_intervals))

            status("waiting")
            if self.clock_cfg.start_timeout_s > 0 and not self._wait_for_bidder(
                    self.clock_cfg.start_timeout_s):
                if not self.stop.is_set():
                    log.warning("no bidder %s alive after %.1f s: starting without it", agent,
                                self.clock_cfg.start_timeout_s)
            status("running")
            t0 = self._now()
            gate_closed_at = t0
            self._published_at = t0
            while not env.done and not self.stop.is_set():
                t = env.interval_id
                telemetry = msgspec.structs.replace(env.telemetry(), epoch=self.epoch)
                if lockstep:
                    deadline, gate_unix = self._now() + self.clock_cfg.gate_timeout_s, None
                else:
                    deadline = t0 + (len(records) + 1) * window_s
                    gate_unix = self._wall() + (deadline - self._now())
                state = msgspec.structs.replace(env.market_state(), epoch=self.epoch,
                                                gate_closure_unix_s=gate_unix)
                self._publish(pubs["telemetry"], k.telemetry(agent), telemetry)
                self._publish(pubs["state"], k.state, state)
                self._published_at = self._now()
                if records:
                    self.gate_to_state_s.append(self._published_at - gate_closed_at)
                n_timed = len(self.state_to_bid_s)
                bid = self._collect(session, t, deadline, lockstep)
                bid_ms = (self.state_to_bid_s[-1] * 1e3
                          if len(self.state_to_bid_s) > n_timed and bid is not None else None)
                gate_closed_at = self._now()
                if self.stop.is_set() and bid is None:
                    break  # stopped during the gate: this interval is not cleared
                offer = None if bid is None or bid.abstain else bid
                no_bid += bid is None
                after = check_bid(cfg.battery, scenario.energy_hours, offer, state, telemetry)
                shadow = env.shadow(bid) if bid is not None else None  # cleared alone, not applied
                outcome = env.step_bid(offer)
                records.append(interval_record(outcome, bid, violation_after_shield=after.any))
                c = outcome.clearing
                self._publish(pubs["clearing"], k.clearing, Clearing(
                    market_id=k.market_id, epoch=self.epoch, interval_id=t,
                    interval_end=records[-1].interval_end,
                    clearing_price_aud_per_mwh=c.price_aud_per_mwh, demand_mw=outcome.demand_mw,
                    dispatched_total_mw=float(c.offer_dispatch_mw.sum()) + max(c.battery_dispatch_mw, 0.0),
                    unserved_mw=c.unserved_mw, state_to_bid_ms=bid_ms))
                battery = offer if outcome.bid is not None and offer is not None else None
                offer_prices, offer_mws = scenario.stack(t)
                self._publish(pubs["merit_order"], k.merit_order, MeritOrder(
                    market_id=k.market_id, epoch=self.epoch, interval_id=t,
                    interval_end=records[-1].interval_end,
                    offer_price_aud_per_mwh=tuple(np.asarray(offer_prices, float).tolist()),
                    offer_mw=tuple(np.asarray(offer_mws, float).tolist()),
                    offer_dispatched_mw=tuple(c.offer_dispatch_mw.tolist()),
                    demand_mw=scenario.served_mw(t),
                    clearing_price_aud_per_mwh=c.price_aud_per_mwh,
                    battery_price_aud_per_mwh=battery.price_aud_per_mwh if battery else None,
                    battery_power_mw=battery.power_mw if battery else 0.0,
                    battery_dispatched_mw=c.battery_dispatch_mw))
                reason = ("no bid" if bid is None else "abstained" if bid.abstain
                          else outcome.rejected or "")
                self._publish(pubs["dispatch"], k.dispatch(agent), Dispatch(
                    market_id=k.market_id, epoch=self.epoch, agent_id=agent, interval_id=t,
                    dispatched_power_mw=c.battery_dispatch_mw,
                    clearing_price_aud_per_mwh=c.price_aud_per_mwh,
                    revenue_aud=outcome.revenue_aud, accepted=not reason, reason=reason,
                    shadow_dispatched_mw=shadow[0] if shadow else None,
                    shadow_revenue_aud=shadow[1] if shadow else None))
                if not lockstep and not env.done:  # real time: wait for the next window
                    pause = t0 + len(records) * window_s - self._now()
                    if pause > 0:
                        self.stop.wait(pause)
            complete = env.done
            loop_s = self._now() - t0
            self._publish(pubs["telemetry"], k.telemetry(agent),
                          msgspec.structs.replace(env.telemetry(), epoch=self.epoch))
            status("finished" if complete else "failed")
            # Bids that arrived after the last gate are counted too.
            self._drain_late(session, env.interval_id)
            self._leave(declared)
        wall = time.perf_counter() - started
        extra: dict[str, object] = {
            "wall_time_s": wall,
            "complete": complete,
            "service": {
                "epoch": self.epoch,
                "clock": self.clock_cfg.mode,
                "market_id": k.market_id,
                "agent_id": agent,
                "bids_received": self.bids_received,
                "bids_rejected": dict(sorted(self.rejected.items())),
                "bids_rejected_total": int(sum(self.rejected.values())),
                "intervals_without_bid": no_bid,
                "state_to_bid_ms": _percentiles(self.state_to_bid_s),
                "gate_to_next_state_ms": _percentiles(self.gate_to_state_s),
                "intervals_per_s": len(records) / loop_s if loop_s > 0 else 0.0,
                "bid_rule": "the last valid bid before gate closure (lockstep: the first "
                            "valid bid closes the gate)",
            },
            "mpc_failures": int(sum(1 for r in records if r.controller_failed)),
        }
        if scenario.faithful:
            extra["faithful_soe_clip_events"] = env.plant.clip_events
            extra["faithful_soe_clipped_mwh"] = env.plant.clipped_mwh
        summary = summarize(records, scenario=cfg.name, controller="mpc",
                            accounting=cfg.accounting, interval_hours=scenario.interval_hours,
                            seed=cfg.seed,
                            cap_aud_per_mwh=scenario.cap_aud_per_mwh, extra=extra)
        return EmulatorResult(scenario, records, summary, complete)

    def _drain_late(self, session, next_interval: int) -> None:
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, _BidSample):
                self._validate(session, item, next_interval)


def _percentiles(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {}
    import numpy as np

    ms = np.asarray(values_s) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()), "n": int(ms.size)}
