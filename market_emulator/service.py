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

Bid rule (stated once): a bid counts if it is no larger than a bid can be, decodes
(every number finite and in range: :func:`gateway.messages.decode`), its agent id is the
key's and the scenario's battery, it answers the current epoch and the interval whose
gate is open, its sequence number is one that interval can have (``interval_id x
SEQUENCE_PER_INTERVAL`` + a revision below that) and above every earlier valid one of
this agent in the epoch, and it is feasible (:func:`foundation.feasibility.check_bid`:
power within the battery's limits, price within floor and cap, the state of energy
within its limits; an abstention always is). Anything else is rejected with its reason
on the sender's error key, counted in the summary (``bids_rejected``), and has no
effect: it neither becomes the interval's bid nor closes a lockstep gate. At most one
bid per agent per interval counts: the last valid one before gate closure (in lockstep
the gate closes at the first valid bid, since every live bidder has then bid).

Hostile input. A payload is sized before it is decoded (an oversized one is counted
and dropped unread, and its bytes are never copied); when the inbox is full, samples
are shed and counted (``inbox_full``); error reports are rate-limited per sender
(``ERROR_REPORTS_PER_S``; the rest counted in ``error_reports_suppressed``) and quote at
most a short prefix of what they reject; no input can raise out of the loop (an
unexpected failure is counted as ``internal`` and logged).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import msgspec
import numpy as np

from foundation.config import ScenarioConfig
from foundation.feasibility import check_bid
from foundation.records import (
    IntervalRecord,
    append_record,
    interval_record,
    read_journal,
    summarize,
)
from gateway.keys import Keys
from gateway.messages import (
    SEQUENCE_PER_INTERVAL,
    Bid,
    Clearing,
    Dispatch,
    ErrorReport,
    MarketState,
    MarketStatus,
    MeritOrder,
    MessageError,
    Telemetry,
    decode,
    encode,
    too_large,
)
from gateway.session import QOS, ZenohConfig, open_session
from market_emulator.env import MarketEnv
from market_emulator.scenario import Scenario, build_scenario

__all__ = ["EmulatorResult", "EmulatorService", "new_epoch"]

log = logging.getLogger(__name__)

_QUEUE_SIZE = 10_000
MAX_RX_BYTES = 64 * 1024
"""The largest message the market's Zenoh session reassembles (its inputs are bids)."""
ERROR_REPORTS_PER_S = 50.0
"""Error reports per second per sender (a burst of as many); beyond, counted only."""
_QUOTE_CHARS = 40
"""The most of a rejected input an error report or a log line quotes."""


def quote(value: object) -> str:
    """``repr(value)``, cut to a short prefix: what a rejection may echo of its input."""
    text = repr(value)
    return text if len(text) <= _QUOTE_CHARS else f"{text[:_QUOTE_CHARS]}... ({len(text)} chars)"


class _RateLimit:
    """A token bucket per sender: ``allow(key)`` at most ``rate`` a second, a burst of
    as many."""

    def __init__(self, rate: float, clock: Callable[[], float]):
        self.rate, self._now = rate, clock
        self._tokens: dict[str, tuple[float, float]] = {}

    def allow(self, key: str) -> bool:
        now = self._now()
        tokens, then = self._tokens.get(key, (self.rate, now))
        tokens = min(self.rate, tokens + (now - then) * self.rate)
        ok = tokens >= 1.0
        self._tokens[key] = (tokens - 1.0 if ok else tokens, now)
        if len(self._tokens) > 10_000:  # a flood of made-up senders: forget them
            self._tokens.clear()
        return ok


def new_epoch() -> str:
    """A fresh run id: unique across restarts and hosts."""
    return f"{int(time.time())}-{uuid.uuid4().hex[:8]}"


@dataclass
class EmulatorResult:
    scenario: Scenario
    records: list[IntervalRecord]
    summary: dict[str, object]
    complete: bool


class _BidSample(NamedTuple):
    key: str
    payload: bytes
    oversize: str | None = None
    """Why the payload was not copied (too large to decode): then it is empty."""


@dataclass(frozen=True)
class _Alive:
    agent_id: str
    alive: bool


class EmulatorService:
    """One market (one battery) over one scenario. :meth:`run` blocks until done or stopped."""

    def __init__(self, config: ScenarioConfig, *, zenoh: ZenohConfig | None = None,
                 epoch: str | None = None, stop: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time,
                 journal: Path | None = None, resume: bool = False):
        self.config = config
        self.journal = journal
        """Where each cleared interval is appended, flushed (None: nowhere)."""
        self.resume = resume
        """Continue from ``journal``'s records instead of starting afresh."""
        self.failure: str | None = None
        """Why the run stopped early on its own (a journal it cannot write)."""
        svc = config.services
        self.zenoh = zenoh or svc.zenoh
        if self.zenoh.max_message_bytes is None:
            # It takes in bids and liveliness only: a flood of large payloads is dropped
            # by Zenoh before it is reassembled (from 16 KiB to this, counted as oversize).
            self.zenoh = msgspec.structs.replace(self.zenoh, max_message_bytes=MAX_RX_BYTES)
        self.keys = Keys(svc.prefix, svc.market_id)
        self.agent_id = svc.agent_id
        self.clock_cfg = svc.clock
        self.epoch = epoch or new_epoch()
        self.stop = stop or threading.Event()
        self._now = clock
        self._wall = wall_clock
        # A deque and an event rather than a Queue: under a flood the per-sample cost of
        # the hand-over (a lock and a notify each way) was much of the market's time.
        self._inbox: deque[_BidSample] = deque()
        self._wake = threading.Event()
        self._alive_events: queue.SimpleQueue[_Alive] = queue.SimpleQueue()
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
        self._gate: tuple[MarketState, Telemetry] | None = None
        self._energy_hours = 0.0
        self._participant = config.participant
        self._instances: dict[int, set[str]] = {}
        """Interval id -> the bidding processes heard for it (recent intervals only)."""
        self.duplicate_bidder_intervals = 0
        """Intervals for which two processes bid as the one agent."""
        """The open interval's state and the plant's telemetry: what a bid is checked
        against for feasibility at the gate."""
        self._reports = _RateLimit(ERROR_REPORTS_PER_S, clock)
        self.error_reports_suppressed = 0
        self._shed_lock = threading.Lock()
        self.shed: Counter[str] = Counter()
        """Samples dropped in the callback, unread (``inbox_full``)."""
        self._early: Counter[str] = Counter()
        """Rejections decided in the callback from the key alone (merged into the counts)."""
        self._own_bid_key = self.keys.bid(self.agent_id)
        self._foreign = _RateLimit(ERROR_REPORTS_PER_S, clock)

    # ------------------------------------------------------------ zenoh callbacks
    # Short: hand the sample to the worker (the loop below), never work here.
    def _on_bid(self, sample) -> None:
        key = str(sample.key_expr)
        if key != self._own_bid_key:
            # Another agent's key: no battery here, whatever it says. Read and answered at
            # the error reports' rate; beyond it counted unread (a flood on made-up agents
            # costs the loop nothing).
            with self._shed_lock:
                if not self._foreign.allow(key):
                    self._early["unknown_agent"] += 1
                    return
        big = too_large(len(sample.payload), Bid)
        item = _BidSample(key, b"", big) if big else _BidSample(key, sample.payload.to_bytes())
        self._offer(item)

    def _offer(self, item: _BidSample) -> None:
        """Queue without blocking Zenoh's thread: a full inbox sheds (counted)."""
        if len(self._inbox) >= _QUEUE_SIZE:
            with self._shed_lock:
                self.shed["inbox_full"] += 1
            return
        self._inbox.append(item)
        if not self._wake.is_set():
            self._wake.set()

    def _next(self, timeout: float) -> _BidSample | None:
        """The oldest queued sample, waiting up to ``timeout`` (None: none came)."""
        try:
            return self._inbox.popleft()
        except IndexError:
            pass
        self._wake.clear()
        if not self._inbox:  # (one may have come between popleft and clear)
            self._wake.wait(timeout)
        try:
            return self._inbox.popleft()
        except IndexError:
            return None

    def _on_alive(self, sample) -> None:
        import zenoh

        agent = str(sample.key_expr).rsplit("/", 1)[-1]
        self._alive_events.put(_Alive(agent, sample.kind == zenoh.SampleKind.PUT))

    def _on_query(self, query) -> None:
        key = str(query.key_expr)
        with self._latest_lock:
            payload = self._latest.get(key)
        if payload is not None:
            query.reply(key, payload)

    # ------------------------------------------------------------ bids
    def _reject(self, session, agent: str, key: str, kind: str, reason: str,
                interval_id: int | None = None) -> None:
        """Count, and tell the sender (rate-limited): the reason quotes no more than a
        short prefix of the input (:func:`quote`)."""
        self.rejected[kind] += 1
        if not self._reports.allow(agent):
            self.error_reports_suppressed += 1
            return
        log.info("bid on %s rejected (%s): %s", key[:120], kind, reason)
        report = ErrorReport(source_key=key[:200], kind=kind, reason=reason[:400],
                             interval_id=interval_id, epoch=self.epoch)
        session.put(self.keys.error(agent), encode(report), **QOS["error"].publisher_kwargs())

    def _validate(self, session, sample: _BidSample, open_interval: int) -> Bid | None:
        self.bids_received += 1
        key_agent = self.keys.agent_of_bid_key(sample.key) or "_unknown"
        if len(key_agent) > 64:
            key_agent = "_unknown"  # never answer on a key made of the attacker's text
        try:
            return self._check(session, sample, key_agent, open_interval)
        except Exception:  # a bug here must not take the market down: count it, go on
            log.exception("bid on %s: unexpected failure while checking it", sample.key[:120])
            self._reject(session, key_agent, sample.key, "internal",
                         "the market failed to check this bid (its log says why)")
            return None

    def _check(self, session, sample: _BidSample, key_agent: str,
               open_interval: int) -> Bid | None:
        if sample.oversize:
            self._reject(session, key_agent, sample.key, "oversize", sample.oversize)
            return None
        try:
            bid = decode(sample.payload, Bid)
        except MessageError as exc:
            self._reject(session, key_agent, sample.key, "decode", str(exc))
            return None
        t = bid.interval_id
        if bid.agent_id == key_agent == self.agent_id and bid.epoch == self.epoch:
            self._note_instance(bid)
        if bid.agent_id != key_agent:
            self._reject(session, key_agent, sample.key, "agent_mismatch",
                         f"bid names agent {quote(bid.agent_id)} on the key of "
                         f"{quote(key_agent)}", t)
        elif bid.agent_id != self.agent_id:
            self._reject(session, key_agent, sample.key, "unknown_agent",
                         f"agent {quote(bid.agent_id)} has no battery in this market "
                         f"(it has {self.agent_id!r})", t)
        elif bid.epoch != self.epoch:
            self._reject(session, key_agent, sample.key, "wrong_epoch",
                         f"bid for epoch {quote(bid.epoch)}, the market runs {self.epoch!r}", t)
        elif bid.participant and bid.participant != self._participant:
            self._reject(session, key_agent, sample.key, "participant_mismatch",
                         f"the bidder's battery and scenario {quote(bid.participant)} differ "
                         f"from the market's {self._participant} (start both with the same "
                         "config)", t)
        elif t <= self._closed_through and t >= open_interval - 1:
            self._reject(session, key_agent, sample.key, "after_gate_closure",
                         f"interval {t} closed before this bid arrived", t)
        elif t < open_interval:
            self._reject(session, key_agent, sample.key, "past_interval",
                         f"bid for interval {t}, the gate is open for {open_interval}", t)
        elif t > open_interval:
            self._reject(session, key_agent, sample.key, "future_interval",
                         f"bid for interval {t}, the gate is open for {open_interval}", t)
        elif bid.sequence // SEQUENCE_PER_INTERVAL != t:
            self._reject(session, key_agent, sample.key, "sequence_out_of_range",
                         f"sequence {bid.sequence} cannot belong to interval {t} (it must be "
                         f"{t * SEQUENCE_PER_INTERVAL} to {(t + 1) * SEQUENCE_PER_INTERVAL - 1})",
                         t)
        elif bid.sequence <= self._last_sequence.get(bid.agent_id, -1):
            last = self._last_sequence[bid.agent_id]
            kind = "repeated_sequence" if bid.sequence == last else "stale_sequence"
            self._reject(session, key_agent, sample.key, kind,
                         f"sequence {bid.sequence} is not above {last}, the last valid one", t)
        elif (broken := self._infeasible(bid)):
            self._reject(session, key_agent, sample.key, "infeasible",
                         f"the bid breaks {broken}: a battery cannot follow it", t)
        else:
            self._last_sequence[bid.agent_id] = bid.sequence
            return bid
        return None

    def _note_instance(self, bid: Bid) -> None:
        """Note which process bid for this interval; two for one agent are reported (a
        bidder started twice, or one restarted inside an interval)."""
        if not bid.instance:
            return
        seen = self._instances.setdefault(bid.interval_id, set())
        if bid.instance not in seen:
            seen.add(bid.instance)
            if len(seen) == 2:
                self.duplicate_bidder_intervals += 1
                if self.duplicate_bidder_intervals == 1:
                    log.warning("two bidder processes bid as %s for interval %d (%s): only "
                                "one bidder per agent may run", bid.agent_id, bid.interval_id,
                                ", ".join(sorted(seen)))
        for old in [k for k in self._instances if k < bid.interval_id - 4]:
            del self._instances[old]

    def _infeasible(self, bid: Bid) -> str:
        """What an offer breaks at the open gate ("" when it is feasible, or abstains)."""
        if bid.abstain or self._gate is None:
            return ""
        state, telemetry = self._gate
        return ", ".join(check_bid(self.config.battery, self._energy_hours, bid, state,
                                   telemetry).kinds)

    def _collect(self, session, t: int, deadline: float, lockstep: bool,
                 until: Callable[[], bool] | None = None) -> Bid | None:
        """Bids for interval ``t`` until the gate closes at ``deadline`` (monotonic), or
        as soon as ``until()`` is true (the feed: the interval's report has arrived)."""
        chosen: Bid | None = None
        while not self.stop.is_set():
            remaining = deadline - self._now()
            if remaining <= 0 or (until is not None and until()):
                break
            item = self._next(min(remaining, 0.1 if until is None else 0.02))
            if item is None:
                continue
            self._drain_alive()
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
        """Apply the liveliness changes that came so far (their own queue: a flood of bids
        can neither shed nor delay them)."""
        while not self._alive_events.empty():
            self._set_alive(self._alive_events.get_nowait())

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
        self._energy_hours = scenario.energy_hours
        k, agent = self.keys, self.agent_id
        lockstep = self.clock_cfg.mode == "lockstep"
        window_s = scenario.interval_hours * 3600.0 / self.clock_cfg.speed
        records: list[IntervalRecord] = []
        if self.resume and self.journal is not None and self.journal.exists():
            records = read_journal(self.journal)
            if records:
                last = records[-1]
                env.resume_at(len(records), last.soe_mwh, last.clearing_price_aud_per_mwh)
                log.info("emulator: resuming after %d intervals (%s)", len(records),
                         last.interval_end)
        resumed = len(records)
        journal = None
        if self.journal is not None:
            self.journal.parent.mkdir(parents=True, exist_ok=True)
            journal = self.journal.open("a" if self.resume else "w")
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
                    deadline = t0 + (len(records) - resumed + 1) * window_s
                    gate_unix = self._wall() + (deadline - self._now())
                state = msgspec.structs.replace(env.market_state(), epoch=self.epoch,
                                                gate_closure_unix_s=gate_unix)
                self._publish(pubs["telemetry"], k.telemetry(agent), telemetry)
                self._publish(pubs["state"], k.state, state)
                self._published_at = self._now()
                self._gate = (state, telemetry)
                if len(records) > resumed:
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
                if journal is not None:
                    try:
                        append_record(journal, records[-1])
                    except OSError as exc:  # a full disk: stop here, what is cleared is kept
                        self.failure = f"cannot append to {self.journal}: {exc.strerror}"
                        log.error("emulator: %s: stopping", self.failure)
                        self.stop.set()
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
                    pause = t0 + (len(records) - resumed) * window_s - self._now()
                    if pause > 0:
                        self.stop.wait(pause)
            complete = env.done
            if journal is not None:
                try:
                    journal.close()
                except OSError:
                    pass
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
            "resumed_after_intervals": resumed,
            "service": {
                "epoch": self.epoch,
                "clock": self.clock_cfg.mode,
                "market_id": k.market_id,
                "agent_id": agent,
                "bids_received": self.bids_received + sum(self._early.values()),
                "bids_rejected": dict(sorted((self.rejected + self._early).items())),
                "bids_rejected_total": int(sum(self.rejected.values())
                                           + sum(self._early.values())),
                "samples_shed": dict(self.shed),
                "error_reports_suppressed": self.error_reports_suppressed,
                "duplicate_bidder_intervals": self.duplicate_bidder_intervals,
                "intervals_without_bid": no_bid,
                "state_to_bid_ms": _percentiles(self.state_to_bid_s),
                "gate_to_next_state_ms": _percentiles(self.gate_to_state_s),
                "intervals_per_s": (len(records) - resumed) / loop_s if loop_s > 0 else 0.0,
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
        while self._inbox:
            self._validate(session, self._inbox.popleft(), next_interval)


def _percentiles(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {}
    import numpy as np

    ms = np.asarray(values_s) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()), "n": int(ms.size)}
