"""The market's gate: which bid counts, and how hostile input is kept harmless.

Used by the emulator service and the feed adapter alike. Zenoh's callbacks hand it
samples (:meth:`BidGate.on_bid`, :meth:`BidGate.on_alive`); the market's loop opens the
gate of an interval (:meth:`BidGate.open`) and takes its bid out
(:meth:`BidGate.collect`); :meth:`BidGate.counts` is what the summary reports.

Bid rule (stated once): a bid counts if it is no larger than a bid can be, decodes
(every number finite and in range: :func:`gateway.messages.decode`), its agent id is the
key's and the scenario's battery, it states the market's battery and scenario (or none),
it answers the current epoch and the interval whose gate is open, its sequence number
is one that interval can have (``interval_id x SEQUENCE_PER_INTERVAL`` + a revision
below that) and above every earlier valid one of this agent in the epoch, and it is
feasible (:func:`foundation.feasibility.check_bid`: power within the battery's limits,
price within floor and cap, the state of energy within its limits; an abstention always
is), and a band bid keeps the NEM's rules (:mod:`foundation.bands`: ten increasing
prices per side within the limits, fixed for the trading day; a rebid says why; each
broken rule its own rejection, ``band_*`` and ``rebid_without_reason``). Anything else
is rejected with its reason on the sender's error key, counted
(``bids_rejected``), and has no effect: it neither becomes the interval's bid nor
closes a lockstep gate. At most one bid per agent per interval counts: the last valid
one before gate closure (in lockstep the gate closes at the first valid bid, since
every live bidder has then bid).

Hostile input. A payload is sized before it is decoded (an oversized one is counted
and dropped unread, its bytes never copied); samples on another agent's key beyond the
error-report rate are counted unread (``unknown_agent``); when the inbox is full,
samples are shed and counted (``samples_shed``); liveliness has its own queue, so a
flood can neither shed nor delay a bidder's arrival; error reports are rate-limited per
sender (``ERROR_REPORTS_PER_S``; the rest counted in ``error_reports_suppressed``) and
quote at most a short prefix of what they reject; no input can raise out of the loop
(an unexpected failure is counted as ``internal`` and logged). Two processes bidding as
the one agent are reported (``duplicate_bidder_intervals``).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from foundation.bands import BandBook
from foundation.config import ScenarioConfig
from foundation.feasibility import check_bid
from gateway.keys import Keys
from gateway.messages import (
    SEQUENCE_PER_INTERVAL,
    Bid,
    ErrorReport,
    MarketState,
    MessageError,
    Telemetry,
    decode,
    encode,
    too_large,
)
from gateway.session import QOS

__all__ = ["ERROR_REPORTS_PER_S", "LATE_MOST_S", "LATE_QUIET_S", "BidGate", "quote"]

LATE_QUIET_S = 0.2
"""After the run, bids are still counted until the bid keys have been quiet this long..."""
LATE_MOST_S = 2.0
"""... or for at most this long (a flood beside the run cannot hold the market open)."""

log = logging.getLogger(__name__)

_QUEUE_SIZE = 10_000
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


class _BidSample(NamedTuple):
    key: str
    payload: bytes
    oversize: str | None = None
    """Why the payload was not copied (too large to decode): then it is empty."""


@dataclass(frozen=True)
class _Alive:
    agent_id: str
    alive: bool


class BidGate:
    """The gate of one market with one battery (``config.services.agent_id``)."""

    def __init__(self, config: ScenarioConfig, keys: Keys, epoch: str, *,
                 clock: Callable[[], float] = time.monotonic,
                 stop: threading.Event | None = None):
        self.config = config
        self.keys = keys
        self.agent_id = config.services.agent_id
        self.epoch = epoch
        self.stop = stop or threading.Event()
        self._now = clock
        self._participant = config.participant
        # A deque and an event rather than a Queue: under a flood the per-sample cost of
        # the hand-over (a lock and a notify each way) was much of the market's time.
        self._inbox: deque[_BidSample] = deque()
        self._wake = threading.Event()
        self._alive_events: queue.SimpleQueue[_Alive] = queue.SimpleQueue()
        self.alive: set[str] = set()
        """The agents whose bidder is alive (their liveliness token is up)."""
        self.rejected: Counter[str] = Counter()
        self.bids_received = 0
        self.error_reports_suppressed = 0
        self.duplicate_bidder_intervals = 0
        """Intervals for which two processes bid as the one agent."""
        self.state_to_bid_s: list[float] = []
        """Per interval with a valid bid: from opening the gate (the state published) to
        receiving the bid."""
        self._last_sequence: dict[str, int] = {}
        self._closed_through = -1
        """Highest interval id whose gate has closed."""
        self._open: tuple[MarketState, Telemetry, float] | None = None
        """The open interval's state, the plant's telemetry and the interval's energy
        hours: what a bid is checked against for feasibility."""
        self._opened_at = 0.0
        self._instances: dict[int, set[str]] = {}
        """Interval id -> the bidding processes heard for it (recent intervals only)."""
        self._owner: str | None = None
        """The bidding process whose bids count (its ``instance``), and the last interval
        it bid for: another process's bid is refused while the owner is live (it bid for
        the interval before), and takes over once it has fallen silent (a restart)."""
        self._owner_last = -1
        self.bidders: dict[str, int] = {}
        """Each process whose bid counted, numbered in the order it first did (1, 2...)."""
        self._reports = _RateLimit(ERROR_REPORTS_PER_S, clock)
        # What Zenoh's threads count (under this lock): read by counts().
        self._callback_lock = threading.Lock()
        self._shed: Counter[str] = Counter()
        self._early: Counter[str] = Counter()
        self._own_bid_key = keys.bid(self.agent_id)
        self._foreign = _RateLimit(ERROR_REPORTS_PER_S, clock)
        self.book = BandBook()
        """The battery's standing band bid in the trading day (the last that counted)."""

    # ------------------------------------------------------------ Zenoh's callbacks
    # Short: hand the sample to the loop, never work here.
    def on_bid(self, sample) -> None:
        key = str(sample.key_expr)
        if key != self._own_bid_key:
            # Another agent's key: no battery here, whatever it says. Read and answered at
            # the error reports' rate; beyond it counted unread (a flood on made-up agents
            # costs the loop nothing).
            with self._callback_lock:
                if not self._foreign.allow(key):
                    self._early["unknown_agent"] += 1
                    return
        big = too_large(len(sample.payload), Bid)
        self._offer(_BidSample(key, b"", big) if big
                    else _BidSample(key, sample.payload.to_bytes()))

    def on_alive(self, sample) -> None:
        import zenoh

        agent = str(sample.key_expr).rsplit("/", 1)[-1]
        self._alive_events.put(_Alive(agent, sample.kind == zenoh.SampleKind.PUT))

    def _offer(self, item: _BidSample) -> None:
        """Queue without blocking Zenoh's thread: a full inbox sheds (counted)."""
        if len(self._inbox) >= _QUEUE_SIZE:
            with self._callback_lock:
                self._shed["inbox_full"] += 1
            return
        self._inbox.append(item)
        if not self._wake.is_set():
            self._wake.set()

    # ------------------------------------------------------------ the loop's side
    def open(self, state: MarketState, telemetry: Telemetry, energy_hours: float) -> None:
        """The gate of ``state.interval_id`` opens (its state has just been published)."""
        self._open = (state, telemetry, energy_hours)
        self._opened_at = self._now()

    def collect(self, session, t: int, deadline: float, lockstep: bool,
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
                    self.state_to_bid_s.append(self._now() - self._opened_at)
                chosen = bid  # the last valid one before gate closure
                if lockstep:
                    break  # every live bidder (one battery) has bid
        self._closed_through = t
        if chosen is not None and chosen.bands is not None:
            self.book.count(chosen.bands)
        return chosen

    def wait_for_bidder(self, timeout_s: float) -> bool:
        """Until the battery's bidder is alive (False: not within ``timeout_s``)."""
        deadline = self._now() + timeout_s
        while not self.stop.is_set():
            self._drain_alive()
            if self.agent_id in self.alive:
                return True
            if self._now() >= deadline:
                return False
            time.sleep(0.02)
        return False

    def drain_late(self, session, next_interval: int, *, quiet_s: float = 0.0,
                   most_s: float = 0.0) -> None:
        """Count what arrived after the last gate (it is rejected, with its reason), and
        what still arrives until the bid keys have been quiet for ``quiet_s`` (at most
        ``most_s``): a sample a peer sent just before the run ended is counted, not lost
        with the session."""
        end = self._now() + most_s
        while (item := self._next(max(0.0, min(quiet_s, end - self._now())))) is not None:
            self._validate(session, item, next_interval)

    def counts(self) -> dict[str, object]:
        """What the gate saw, for the summary's ``service`` block."""
        with self._callback_lock:
            early, shed = Counter(self._early), dict(self._shed)
        rejected = self.rejected + early
        return {
            "bids_received": self.bids_received + sum(early.values()),
            "bids_rejected": dict(sorted(rejected.items())),
            "bids_rejected_total": int(sum(rejected.values())),
            "samples_shed": shed,
            "error_reports_suppressed": self.error_reports_suppressed,
            "duplicate_bidder_intervals": self.duplicate_bidder_intervals,
            "bidder_processes": dict(self.bidders),
        }

    # ------------------------------------------------------------ inside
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

    def _drain_alive(self) -> None:
        """Apply the liveliness changes that came so far."""
        while not self._alive_events.empty():
            item = self._alive_events.get_nowait()
            was = item.agent_id in self.alive
            (self.alive.add if item.alive else self.alive.discard)(item.agent_id)
            if was != item.alive:
                log.info("bidder %s is %s", item.agent_id, "alive" if item.alive else "gone")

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
        elif (clash := self._other_process(bid, t)):
            self._reject(session, key_agent, sample.key, "second_bidder", clash, t)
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
        elif (rule := self._band_rule(bid)) is not None:
            self._reject(session, key_agent, sample.key, rule.kind, rule.reason, t)
        elif (broken := self._infeasible(bid)):
            self._reject(session, key_agent, sample.key, "infeasible",
                         f"the bid breaks {broken}: a battery cannot follow it", t)
        else:
            self._last_sequence[bid.agent_id] = bid.sequence
            if bid.instance:
                if self._owner is not None and bid.instance != self._owner:
                    log.warning("bidder process %s takes over %s from %s (silent since "
                                "interval %d)", quote(bid.instance), bid.agent_id,
                                self._owner, self._owner_last)
                self._owner, self._owner_last = bid.instance, t
                self.bidders.setdefault(bid.instance, len(self.bidders) + 1)
            return bid
        return None

    def _other_process(self, bid: Bid, t: int) -> str:
        """Why ``bid`` comes from a second bidder of the agent ("" when it does not): its
        process is not the one whose bids count, and that one bid for the interval
        before (it is live)."""
        owner = self._owner
        if not bid.instance or owner is None or bid.instance == owner \
                or self._owner_last < t - 1:
            return ""
        return (f"bidder process {quote(bid.instance)} bids as {bid.agent_id}, whose bids "
                f"come from process {owner} (it bid for interval {self._owner_last}): one "
                "bidder per agent; stop one")

    def bidder_of(self, bid: Bid | None) -> int | None:
        """The number of the process whose bid this is (1 the first to count, ...; None:
        no bid, or one that names no process: :func:`interval_record` counts it as 1)."""
        return None if bid is None else self.bidders.get(bid.instance)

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

    def _band_rule(self, bid: Bid):
        """The NEM rule a band bid breaks at the open gate (None: none, or not bands)."""
        if bid.bands is None or bid.abstain or self._open is None:
            return None
        state, _, _ = self._open
        return self.book.check(bid.bands, state.interval_end,
                               floor_aud_per_mwh=state.price_floor_aud_per_mwh,
                               cap_aud_per_mwh=state.price_cap_aud_per_mwh,
                               battery=self.config.battery,
                               load_rule=self.config.market.battery_load_rule)

    def _infeasible(self, bid: Bid) -> str:
        """What an offer breaks at the open gate ("" when it is feasible, or abstains)."""
        if bid.abstain or self._open is None:
            return ""
        state, telemetry, energy_hours = self._open
        return ", ".join(check_bid(self.config.battery, energy_hours, bid, state,
                                   telemetry).kinds)
