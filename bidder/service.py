"""The bidder service: supervisor and shield (later the policy) behind the gateway.

Inputs:  ``<p>/market/<m>/state`` (MarketState), ``<p>/asset/<agent>/telemetry``
         (Telemetry), ``<p>/market/<m>/dispatch/<agent>`` (Dispatch), ``status`` and the
         agent's error key.
Outputs: ``<p>/market/<m>/bid/<agent>`` (Bid); liveliness ``<p>/alive/bidder/<m>/<agent>``;
         a model-based controller's learned merit order on ``<p>/agent/<agent>/response``
         (ResponseCurve, every ``RESPONSE_EVERY`` intervals, best effort: for the view).
A learned controller also reads ``<p>/agent/<agent>/policy`` (PolicyWeights),
``transition_ack`` and, in strict mode, ``action`` (PolicyAction: the trainer's actor
mean for the state it waits on; without a usable one within ``query_weights_s`` it asks
the trainer's policy queryable for the current weights), and writes ``transition``
(Transition).

It keeps nothing it cannot recompute: the state of energy comes only from Telemetry
(the one with the same epoch and the interval before the state's), the sequence number
of a bid is ``interval_id * 1000`` (a restarted bidder recomputes it), and a new epoch
(a restarted emulator) resets the controller, as a fresh run would. On start it asks
the emulator's queryables for the latest telemetry and state, so it resumes at once.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from datetime import datetime, timedelta

import msgspec
import numpy as np

from bidder.agent import BidderCore
from bidder.controller import Outcome
from bidder.registry import SPECS, make_controller
from bidder.shield import Shield
from foundation.config import ScenarioConfig
from gateway.keys import Keys
from gateway.messages import (
    SEQUENCE_PER_INTERVAL,
    ActionQuery,
    Dispatch,
    ErrorReport,
    MarketState,
    MarketStatus,
    MessageError,
    PolicyAction,
    PolicyWeights,
    ResponseCurve,
    Telemetry,
    Transition,
    TransitionAck,
    decode,
    encode,
    too_large,
)
from gateway.session import QOS, ZenohConfig, direct, open_session

__all__ = ["BidderService", "BidderStats"]

log = logging.getLogger(__name__)

RESPONSE_EVERY = 24
"""A model-based controller's learned merit order goes to the view every this many
intervals (half a day at 30 minutes)."""

_QUEUE_SIZE = 10_000
_QUIET = frozenset({"telemetry", "dispatch"})
"""Streams whose samples do not wake the main loop unless it is waiting for one of them
(:meth:`BidderService._await_sample`): the market sends an interval's telemetry just
before its state, and the previous interval's dispatch just after, so a loop waiting for
the state was woken for the telemetry first, a wake-up per interval that did nothing.
They wait in the inbox and are handled, in their order, with the sample that wakes it."""
_STREAM_TYPES = {"state": MarketState, "telemetry": Telemetry, "dispatch": Dispatch,
                 "status": MarketStatus, "error": ErrorReport, "policy": PolicyWeights,
                 "ack": TransitionAck, "action": PolicyAction}


@dataclass
class BidderStats:
    states: int = 0
    bids_sent: int = 0
    epochs: list[str] = field(default_factory=list)
    dispatch_accepted: int = 0
    dispatch_not_accepted: int = 0
    market_errors: Counter[str] = field(default_factory=Counter)
    """Rejections the market reported on this agent's error key, by kind."""
    bad_input: Counter[str] = field(default_factory=Counter)
    """Inputs this bidder could not use, by stream (undecodable, missing telemetry, late)."""
    finished: bool = False
    no_market: bool = False
    refused_market: str = ""
    """Why this bidder would not bid into the market it heard ("" when it did): a
    controller given the other players' offers on a real market's feed."""
    """It gave up: no market was heard within ``no_market_s`` (``exit_on_finish`` only)."""
    transitions_sent: int = 0
    transitions_resent: int = 0
    transitions_acked: int = 0
    weights_loaded: int = 0
    weights_rejected: Counter[str] = field(default_factory=Counter)
    """Weights payloads refused, by reason (the last good weights stay)."""
    weights_timeouts: int = 0
    """Strict mode: intervals where the weights including the last transition did not come
    in time (the bid was made on the last good weights)."""
    weights_queries: int = 0
    """Strict mode: queries for the trainer's current weights, made when neither a usable
    action nor the weights came within ``query_weights_s``."""
    actions_used: int = 0
    """Strict mode: intervals acted on the trainer's PolicyAction (the rest on weights)."""
    actions_asked: int = 0
    """Strict mode: ActionQueries sent (acts that no transition precedes: an epoch's first)."""
    actions_refused: Counter[str] = field(default_factory=Counter)
    """PolicyActions not used, by reason (another agent's, older than awaited, for another
    observation, for no awaited interval); the bidder waits for the weights instead."""
    decide_s: list[float] = field(default_factory=list)
    """Per bid: time from the state's arrival in this process to the bid's publication."""
    late_bids: int = 0
    """Bids published after their gate closed (the wall-clock gate, or in lockstep the
    market's gate timeout): the plan takes longer than the gate gives."""


_CANDIDATES = 8
"""Epochs announced and not yet confirmed by a state, kept (a flood of made-up ones
pushes out only each other and the oldest)."""
_TELEMETRY_KEPT = 16
_STATUS_ASK_S = 1.0
"""A state of an epoch no status announced asks the market's status at most this often."""


@dataclass(frozen=True)
class _Run:
    """The epoch acted on: its span (None: open-ended, a feed) and its first state's id and
    interval end, from which every later state's end follows."""

    span: int | None
    first_id: int
    first_end: datetime
    hours: float

    @classmethod
    def first(cls, state: MarketState, span: int | None) -> _Run | None:
        end = _time(state.interval_end)
        if end is None:
            return None
        return cls(span, state.interval_id, end, state.interval_hours)

    def consistent(self, state: MarketState) -> bool:
        end = _time(state.interval_end)
        if end is None or state.interval_hours != self.hours:
            return False
        try:
            return end == self.first_end + timedelta(
                minutes=round(self.hours * 60) * (state.interval_id - self.first_id))
        except OverflowError:  # (an id no calendar reaches)
            return False


def _time(text: str) -> datetime | None:
    try:
        return datetime.fromisoformat(text)
    except (ValueError, OverflowError):
        return None


@dataclass(frozen=True)
class _Awaited:
    """Strict mode: what the next act waits for, once its transition is sent."""

    interval_id: int
    version: int
    """The weights version that includes the transition."""
    observation: tuple[float, ...]
    """The state the act is for (the transition's next observation)."""


class _AwaitedPolicy:
    """The trainer's policy as a learned controller sees it: ``ready()`` (called once its
    supervisor has planned) waits for the weights that include the last transition, or
    for the trainer's action computed with them (``acting()``: the PolicyAction for this
    act, or None), and the actor's mean is then that action's, else the weights'."""

    def __init__(self, holder, ready, acting):
        self._holder = holder
        self.ready = ready
        self._acting = acting

    @property
    def version(self) -> int:
        a = self._acting()
        return a.version if a is not None else self._holder.version

    @property
    def has_weights(self) -> bool:
        return self._acting() is not None or self._holder.has_weights

    def actor_mean(self, observation):
        a = self._acting()
        if a is not None:
            if a.observation == tuple(observation.tolist()):
                # float32 values sent as JSON floats: back to float32 exactly
                return np.array(a.actor_mean, dtype=np.float32)
            # (checked on arrival against the awaited state: this is not expected)
            log.warning("interval %d: the trainer's action is for another observation: "
                        "acting on weights version %d", a.interval_id, self._holder.version)
        return self._holder.actor_mean(observation)


class BidderService:
    """One battery's bidder. :meth:`run` blocks until stopped (or the market finishes)."""

    def __init__(self, config: ScenarioConfig, controller: str = "mpc", *,
                 zenoh: ZenohConfig | None = None, stop: threading.Event | None = None,
                 exit_on_finish: bool = False, telemetry_wait_s: float = 1.0,
                 learning: str = "strict", weights_timeout_s: float = 30.0,
                 resend_s: float = 5.0, outbox_drain_s: float = 60.0,
                 no_market_s: float = 120.0, query_weights_s: float = 0.5):
        self.config = config
        self.controller_name = controller
        svc = config.services
        self.zenoh = zenoh or svc.zenoh
        self.keys = Keys(svc.prefix, svc.market_id)
        self.agent_id = svc.agent_id
        self.stop = stop or threading.Event()
        self.exit_on_finish = exit_on_finish
        self.telemetry_wait_s = telemetry_wait_s
        self.stats = BidderStats()
        self._shed: Counter[str] = Counter()
        """Samples dropped in Zenoh's callbacks (only they write it; merged into
        ``stats.bad_input`` at the end)."""
        self._participant = config.participant
        self._instance = uuid.uuid4().hex[:12]
        # A deque and an event, as the market's gate has them: queue.Queue's lock and
        # condition on each side of the hand-over cost the loop's wake-up.
        self._inbox: deque[tuple[str, bytes, float]] = deque()
        self._wake = threading.Event()
        self._awaiting: str | None = None
        """The quiet stream the main loop waits for now (it wakes for that one too)."""
        self._epoch: str | None = None
        self._run: _Run | None = None
        """What the market announced of the epoch acted on (its span, its first state)."""
        self._candidates: OrderedDict[str, MarketStatus] = OrderedDict()
        """Epochs a status announced that no state has confirmed yet (a few, newest last)."""
        self._status_asked = -float("inf")
        self._core: BidderCore | None = None
        self._telemetry: dict[tuple[str, int], Telemetry] = {}
        """Recent telemetry by (epoch, interval applied): the state's is looked up by its
        own id, so a forged one for another interval cannot take its place."""
        self._last_bid_interval = -1
        self._pending: MarketState | None = None
        self._pending_since = 0.0
        self.learning = learning
        self.weights_timeout_s = weights_timeout_s
        self.resend_s = resend_s
        self.query_weights_s = query_weights_s
        self.outbox_drain_s = outbox_drain_s
        self.no_market_s = no_market_s
        """Heard nothing of any market for this long: say so (and, with ``exit_on_finish``,
        give up: a run that has ended, or an address where nothing listens)."""
        self._revenue: dict[tuple[str, int], Dispatch] = {}
        self._last_dispatch = -1
        self._outbox: dict[tuple[str, int], tuple[bytes, float]] = {}
        self._holder = None
        self._awaited: _Awaited | None = None
        """Strict mode: what the next act waits for."""
        self._action: PolicyAction | None = None
        """A usable PolicyAction for ``_awaited`` that has arrived."""
        self._acting_on: PolicyAction | None = None
        """The PolicyAction the act in progress uses (None: the weights)."""
        self._deciding: MarketState | None = None
        """The state the act in progress is for."""
        self._asker = None
        """Strict mode, the paper learner: the querier of the trainer's action queryable."""
        policy = SPECS[controller].policy if controller in SPECS else ""
        self._bounds = None
        if policy:
            from trainer.bounds import LearnerBounds
            from trainer.holder import PolicyHolder

            self._bounds = LearnerBounds.from_config(config, residual=policy == "residual")
            self._holder = PolicyHolder(config.residual if policy == "residual"
                                        else config.supervised_ac, self.agent_id)

    def _new_core(self) -> BidderCore:
        learner = ({"policy": _AwaitedPolicy(self._holder, self._await_weights,
                                             lambda: self._acting_on),
                    "sink": self._send_transition} if self._holder is not None else {})
        ctrl = make_controller(self.controller_name, self.config, **learner)
        return BidderCore(ctrl, Shield(self.config.battery, self.config.energy_hours),
                          self.agent_id)

    # ------------------------------------------------------------ callbacks: queue only
    def _cb(self, stream: str):
        def put(sample) -> None:
            # Never block Zenoh's thread: a flood that fills the inbox is shed, counted.
            big = too_large(len(sample.payload), _STREAM_TYPES[stream])
            if big:
                self._shed[f"{stream}_oversize"] += 1
                return
            if len(self._inbox) >= _QUEUE_SIZE:
                self._shed[f"{stream}_inbox_full"] += 1
                return
            self._inbox.append((stream, sample.payload.to_bytes(), time.perf_counter()))
            # (Read after the append: a loop that starts awaiting this stream later finds
            # the sample in the inbox before it waits.)
            if not self._wake.is_set() and (stream not in _QUIET or self._awaiting == stream):
                self._wake.set()
        return put

    # ------------------------------------------------------------ handling
    def _decode(self, stream: str, payload: bytes, type_):
        try:
            return decode(payload, type_)
        except MessageError as exc:
            self.stats.bad_input[f"{stream}_undecodable"] += 1
            log.warning("ignored a %s sample: %s", stream, exc)
            return None

    def _handle(self, stream: str, payload: bytes, arrived: float) -> None:
        try:
            self._handle_one(stream, payload, arrived)
        except Exception:  # no input may take the bidder down: count it, log it, go on
            self.stats.bad_input[f"{stream}_internal"] += 1
            log.exception("a %s sample could not be handled", stream)

    def _handle_one(self, stream: str, payload: bytes, arrived: float) -> None:
        if stream == "telemetry":
            tel = self._decode(stream, payload, Telemetry)
            if tel is not None and tel.agent_id == self.agent_id:
                self._on_telemetry(tel)
        elif stream == "state":
            state = self._decode(stream, payload, MarketState)
            if state is not None:
                self.stats.states += 1
                self._on_state(state, arrived)
        elif stream == "policy":
            w = self._decode(stream, payload, PolicyWeights)
            if w is not None and self._holder is not None:
                from trainer.holder import WeightsError

                try:
                    self._holder.load(w)
                    self.stats.weights_loaded += 1
                except WeightsError as exc:
                    if exc.kind != "stale" or w.version < self._holder.version:
                        self.stats.weights_rejected[exc.kind] += 1
                        log.warning("weights version %d rejected (%s): %s", w.version,
                                    exc.kind, exc)
        elif stream == "action":
            a = self._decode(stream, payload, PolicyAction)
            if a is not None:
                self._on_action(a)
        elif stream == "ack":
            a = self._decode(stream, payload, TransitionAck)
            if a is not None and a.agent_id == self.agent_id:
                for t in a.interval_ids:
                    if self._outbox.pop((a.epoch, t), None) is not None:
                        self.stats.transitions_acked += 1
        elif stream == "dispatch":
            d = self._decode(stream, payload, Dispatch)
            if d is not None and d.epoch == self._epoch and d.interval_id > self._last_dispatch:
                self._last_dispatch = d.interval_id  # (a queried one may repeat the last)
                if self._holder is not None or (self._core is not None
                                                and self._core.awaiting == d.interval_id):
                    # a learner's reward (a policy's, or the day ledger of a value learner
                    # that waits for this one) needs the outcome
                    self._revenue[(d.epoch, d.interval_id)] = d
                if d.accepted:
                    self.stats.dispatch_accepted += 1
                else:
                    self.stats.dispatch_not_accepted += 1
        elif stream == "status":
            st = self._decode(stream, payload, MarketStatus)
            if st is not None:
                self._on_status(st)
        elif stream == "error":
            rep = self._decode(stream, payload, ErrorReport)
            if rep is not None:
                self.stats.market_errors[rep.kind] += 1
                log.warning("the market rejected input on %s: %s", rep.source_key, rep.reason)

    # ------------------------------------------------------------ what the market says
    # The bidder checks what it hears as the market checks bids: an epoch is taken up only
    # once its market's status announced it and a state of it followed; ids are within
    # the span announced and each state's interval end follows from its id; a run is
    # finished only once the telemetry of its last interval is in. Each refusal is counted
    # in ``stats.bad_input``. (A peer that forges a consistent status, state and telemetry
    # together can only be stopped by the access-control router: docs/services.md.)
    def _refuse(self, kind: str, why: str) -> None:
        self.stats.bad_input[kind] += 1
        if self.stats.bad_input[kind] <= 3:  # (a flood logs three, counts all)
            log.warning("refused: %s", why)

    def _span_of(self, epoch: str) -> tuple[bool, int | None]:
        """(known, span): the span announced for ``epoch`` (None: open-ended, a feed)."""
        if self._run is not None and epoch == self._epoch:
            return True, self._run.span
        st = self._candidates.get(epoch)
        if st is None:
            return False, None
        return True, None if st.open_ended else st.intervals

    def _on_status(self, st: MarketStatus) -> None:
        if st.epoch != self._epoch:
            if st.status in ("waiting", "running"):
                self._candidates[st.epoch] = st
                self._candidates.move_to_end(st.epoch)
                while len(self._candidates) > _CANDIDATES:
                    self._candidates.popitem(last=False)
            return
        run = self._run
        assert run is not None
        if not st.open_ended and (run.span is None or st.intervals != run.span):
            self._refuse("status_span_mismatch", f"a status of epoch {st.epoch} announces "
                         f"{st.intervals} intervals, it announced {run.span}")
        elif st.status == "finished" and not self.stats.finished:
            if self._finished(st):
                self.stats.finished = True
            else:
                self._refuse("status_finished_early",
                             f"a status says epoch {st.epoch} finished before interval "
                             f"{st.next_interval_id - 1}'s telemetry was heard")

    def _finished(self, st: MarketStatus) -> bool:
        """The run is over: every interval announced cleared, and the telemetry after the
        last of them heard (asked for, if it has not come yet)."""
        run = self._run
        assert run is not None
        if run.span is not None and st.next_interval_id != run.span:
            return False
        last = (st.epoch, st.next_interval_id - 1)
        if last not in self._telemetry:
            self._query(self._session, self.keys.telemetry(self.agent_id), "telemetry")
        return last in self._telemetry

    def _within(self, interval_id: int, span: int | None, what: str, *, first: int = 0) -> bool:
        """An interval id within the run's announced span (``first`` .. ``span`` - 1; an
        open-ended run has no end); else refused as ``<what>_out_of_span``. (Telemetry
        starts at -1: the state of energy before the first interval.)"""
        if interval_id >= first and (span is None or interval_id < span):
            return True
        kind = "telemetry" if what == "telemetry" else f"a {what}"
        self._refuse(f"{what}_out_of_span", f"{kind} for interval {interval_id}, outside the "
                     f"{span} intervals announced")
        return False

    def _on_telemetry(self, tel: Telemetry) -> None:
        known, span = self._span_of(tel.epoch)
        if not known:
            self._refuse("telemetry_unknown_epoch", f"telemetry of epoch {tel.epoch[:40]!r}, "
                         "which no market status announced")
            return
        if not self._within(tel.interval_id, span, "telemetry", first=-1):
            return
        if tel.epoch == self._epoch and tel.interval_id < self._last_bid_interval - 1:
            return  # (a queried one repeating the past: of no use)
        self._telemetry[(tel.epoch, tel.interval_id)] = tel
        if len(self._telemetry) > _TELEMETRY_KEPT:
            # The furthest ahead goes: the one a state will ask for next is the nearest.
            del self._telemetry[max(self._telemetry, key=lambda k: k[1])]

    def _on_state(self, state: MarketState, arrived: float) -> None:
        if state.epoch != self._epoch and not self._adopt(state):
            return
        run = self._run
        assert run is not None
        t = state.interval_id
        if not self._within(t, run.span, "state"):
            return
        if not run.consistent(state):
            self._refuse("state_inconsistent", f"a state for interval {t} ending "
                         f"{state.interval_end[:40]!r}: not where interval {run.first_id} "
                         f"ending {run.first_end} puts it")
            return
        if t > self._last_bid_interval and (self._pending is None
                                            or t >= self._pending.interval_id):
            self._pending = state  # a newer state supersedes an unanswered one
            self._pending_since = arrived

    def _adopt(self, state: MarketState) -> bool:
        """A state of another epoch: taken up (a new run) when a status announced its
        epoch and it lies within that span; asked for once a second when none did."""
        if state.epoch not in self._candidates and \
                time.monotonic() - self._status_asked >= _STATUS_ASK_S:
            self._status_asked = time.monotonic()
            self._query(self._session, self.keys.status, "status")
        st = self._candidates.get(state.epoch)
        if st is None:
            self._refuse("state_unknown_epoch", f"a state of epoch {state.epoch[:40]!r}, "
                         "which no market status announced")
            return False
        span = None if st.open_ended else st.intervals
        if not self._within(state.interval_id, span, "state"):
            return False
        spec = SPECS.get(self.controller_name)
        if st.open_ended and spec is not None and spec.knows_offers:
            # A feed: a real market, whose other players' offers nobody is given.
            self.stats.refused_market = (
                f"{self.controller_name} is given the other players' offers, which a real "
                f"market's feed does not publish (it would bid on the config's made-up "
                f"stack); on a feed use a controller that learns the market's response, "
                f"e.g. mpc_dp_learned")
            log.error("%s", self.stats.refused_market)
            self.stop.set()
            return False
        run = _Run.first(state, span)
        if run is None:
            self._refuse("state_inconsistent", "a state whose interval end "
                         f"{state.interval_end[:40]!r} is not a time")
            return False
        del self._candidates[state.epoch]
        self._on_epoch(state.epoch)
        self._run = run
        return True

    def _on_epoch(self, epoch: str) -> None:
        if epoch == self._epoch:
            return
        if self._epoch is not None:
            log.info("new market epoch %s (was %s): resynchronising", epoch, self._epoch)
        self._epoch = epoch
        self.stats.epochs.append(epoch)
        self._core = self._new_core()  # a fresh run, as the in-process one starts
        self._telemetry = {k: v for k, v in self._telemetry.items() if k[0] == epoch}
        self._last_bid_interval = -1
        self._last_dispatch = -1
        self._revenue.clear()
        self._pending = None
        self._awaited = self._action = self._acting_on = None
        self.stats.finished = False

    def _drain(self, timeout: float) -> None:
        """Handle what has arrived, waiting up to ``timeout`` for the first of it."""
        if not self._inbox:
            self._wake.clear()
            if not self._inbox:  # (one may have come between the check and the clear)
                self._wake.wait(timeout)
        while True:
            try:
                item = self._inbox.popleft()
            except IndexError:
                return
            self._handle(*item)

    def _drain_at_exit(self) -> None:
        """What is still in the inbox once nothing more can come in is counted, not lost:
        weights, actions and the rest handled (accepted or refused as ever); a state or a
        status is not acted on any more, and counted as come after the end."""
        while self._inbox:
            stream, payload, arrived = self._inbox.popleft()
            if stream in ("state", "status"):
                self.stats.bad_input[f"{stream}_after_end"] += 1
            else:
                self._handle(stream, payload, arrived)

    def _send_transition(self, msg: Transition) -> None:
        """The sink of the learned controller: publish and keep until acknowledged. In
        strict mode the weights that include it are awaited in :meth:`_await_weights`,
        once the supervisor has planned (the trainer learns meanwhile)."""
        msg = msgspec.structs.replace(msg, participant=self._participant)
        payload = encode(msg)
        self._transition_pub.put(payload)
        self._outbox[(msg.epoch, msg.interval_id)] = (payload, time.monotonic())
        self.stats.transitions_sent += 1
        if self.learning == "strict":
            self._awaited = _Awaited(msg.interval_id + 1, msg.policy_version + 1,
                                     msg.next_observation)
            self._action = None

    def _on_action(self, a: PolicyAction) -> None:
        """A PolicyAction is used only for the act awaited, from the version awaited (or
        newer), for exactly the state acted on; otherwise the weights are awaited."""
        aw = self._awaited
        if a.agent_id != self.agent_id:
            reason = "other_agent"
        elif aw is None or a.epoch != self._epoch or a.interval_id != aw.interval_id:
            reason = "not_awaited"  # (late: the act went ahead on the weights)
        elif a.version < aw.version:
            reason = "stale"
        elif a.observation != aw.observation:
            reason = "observation"
        elif not self._action_in_bounds(a):
            reason = "out_of_bounds"
        else:
            self._action = a
            return
        self.stats.actions_refused[reason] += 1

    def _action_in_bounds(self, a: PolicyAction) -> bool:
        """An actor mean no learner of this scenario could give (3e38: the shield would
        clip it, but its transition would poison the trainer) is refused."""
        from trainer.bounds import BoundsError, check_action

        try:
            check_action(self._bounds, a)
        except BoundsError as exc:
            log.warning("interval %d: the trainer's action refused: %s", a.interval_id, exc)
            return False
        return True

    def _await_weights(self, observation: np.ndarray | None = None) -> None:
        """Strict mode, before the policy acts: the weights that include the transition
        last sent, or the trainer's action computed with them, whichever comes first (or,
        after ``weights_timeout_s``, the last good weights, counted). An act that no
        transition precedes (an epoch's first) asks the trainer for its action on
        ``observation`` (an ActionQuery), else runs the actor on the weights held."""
        self._acting_on = None
        aw = self._awaited
        if aw is None and observation is not None:
            self._ask_action(observation)
            aw = self._awaited
        if aw is None or self._holder is None:
            return
        deadline = time.monotonic() + self.weights_timeout_s
        asked = time.monotonic()
        while self._action is None and self._holder.version < aw.version \
                and not self.stop.is_set():
            if time.monotonic() >= deadline:
                self.stats.weights_timeouts += 1
                log.warning("interval %d: no weights version %d after %.1f s: acting on %d",
                            aw.interval_id, aw.version, self.weights_timeout_s,
                            self._holder.version)
                break
            self._drain(0.01)
            self._resend()
            if time.monotonic() - asked >= self.query_weights_s:
                # No action (lost, or refused) and the weights only every few versions:
                # the trainer answers a query with its current ones.
                self.stats.weights_queries += 1
                self._query(self._session, self.keys.policy(self.agent_id), "policy")
                asked = time.monotonic()
        self._acting_on, self._action, self._awaited = self._action, None, None
        if self._acting_on is not None:
            self.stats.actions_used += 1

    def _ask_action(self, observation: np.ndarray) -> None:
        """Strict mode, the paper learner: ask the trainer for its action on the state
        about to be acted on, with the weights of now (at least those held); its answer
        is checked as a published one (:meth:`_on_action`)."""
        st, asker = self._deciding, self._asker
        if asker is None or self._holder is None or st is None \
                or not asker.matching_status.matching:
            return
        obs = tuple(observation.tolist())
        self._awaited = _Awaited(st.interval_id, self._holder.version, obs)
        self._action = None
        self.stats.actions_asked += 1
        query = encode(ActionQuery(agent_id=self.agent_id, epoch=st.epoch,
                                   interval_id=st.interval_id, observation=obs))
        try:
            for reply in asker.get(payload=query):
                if reply.ok is not None:
                    self._handle("action", reply.ok.payload.to_bytes(), time.perf_counter())
        except Exception as exc:  # the trainer went away: the weights held
            log.info("action query: %s", exc)

    def _wait_first_weights(self, session) -> None:
        assert self._holder is not None
        deadline = time.monotonic() + self.weights_timeout_s
        asked = time.monotonic()
        while not self._holder.has_weights and not self.stop.is_set():
            if time.monotonic() >= deadline:
                log.warning("no weights from the trainer after %.1f s: starting on the "
                            "supervisor alone", self.weights_timeout_s)
                return
            self._drain(0.05)
            if time.monotonic() - asked > 0.5:
                self._query(session, self.keys.policy(self.agent_id), "policy")
                asked = time.monotonic()

    def _resend(self) -> None:
        now = time.monotonic()
        for key, (payload, sent) in list(self._outbox.items()):
            if now - sent >= self.resend_s:
                self._transition_pub.put(payload)
                self._outbox[key] = (payload, now)
                self.stats.transitions_resent += 1

    def _query(self, session, key: str, stream: str) -> None:
        try:
            for reply in session.get(key, timeout=1.0):
                if reply.ok is not None:
                    self._handle(stream, reply.ok.payload.to_bytes(), time.perf_counter())
        except Exception as exc:  # no emulator yet, or it went away: the stream resumes it
            log.info("query %s: %s", key, exc)

    def _observe_last(self, state: MarketState) -> None:
        """A learned controller: the outcome of the previous interval, before acting."""
        core = self._core
        waits = core.awaiting if core is not None else None
        if waits is None or waits != state.interval_id - 1:
            return
        key = (state.epoch, waits)
        self._await_sample(lambda: key in self._revenue, self.keys.dispatch(self.agent_id),
                           "dispatch")
        if key in self._revenue:
            d = self._revenue.pop(key)
            shadow = (None if d.shadow_revenue_aud is None or d.shadow_dispatched_mw is None
                      else (d.shadow_dispatched_mw, d.shadow_revenue_aud))
            core.observe(Outcome(waits, d.revenue_aud, d.dispatched_power_mw, shadow))
        else:
            self.stats.bad_input["missing_dispatch"] += 1
            log.warning("interval %d: no dispatch for interval %d: no transition",
                        state.interval_id, waits)

    def _check_gate(self, state: MarketState) -> None:
        """A bid that went out after its gate closed is counted, and the first says how
        long the plan took against what the gate gives (a horizon too long for it)."""
        took = self.stats.decide_s[-1]
        if state.gate_closure_unix_s is not None:
            late, gives = time.time() > state.gate_closure_unix_s, "the wall-clock gate"
        else:
            timeout = self.config.services.clock.gate_timeout_s
            late, gives = took > timeout, f"the market's gate timeout of {timeout:g} s"
        if not late:
            return
        self.stats.late_bids += 1
        if self.stats.late_bids == 1:
            log.warning("interval %d: the bid took %.3f s from the state's arrival, past %s "
                        "(mpc.horizon %d): it will miss the gate; shorten the horizon or "
                        "lengthen the gate", state.interval_id, took, gives,
                        self.config.mpc.horizon)

    def _publish_response(self, pub, state: MarketState) -> None:
        """A model-based controller's learned merit order, for the view (best effort)."""
        got = self._core.controller.learned_curve() if self._core else None
        if got is None:
            return
        start, price, top, points = got
        pub.put(encode(ResponseCurve(
            agent_id=self.agent_id, epoch=state.epoch, interval_id=state.interval_id,
            served_mw=tuple(map(float, start)), price_aud_per_mwh=tuple(map(float, price)),
            served_max_mw=top, points=points)))

    def _telemetry_for(self, state: MarketState) -> Telemetry | None:
        want = (state.epoch, state.interval_id - 1)
        if not self._await_sample(lambda: want in self._telemetry,
                                  self.keys.telemetry(self.agent_id), "telemetry",
                                  superseded=lambda: self._pending is not state):
            return None
        return self._telemetry[want]

    def _await_sample(self, ok, key: str, stream: str, *, superseded=None) -> bool:
        """Samples of different keys may arrive in another order than they were sent:
        wait up to ``telemetry_wait_s`` for ``ok()``, then ask the key's queryable."""
        deadline = time.monotonic() + self.telemetry_wait_s
        self._awaiting = stream
        try:
            while not ok() and time.monotonic() < deadline and not self.stop.is_set():
                self._drain(0.005)
                if superseded is not None and superseded():
                    return False
        finally:
            self._awaiting = None
        if not ok():
            self._query(self._session, key, stream)
        return ok()

    # ------------------------------------------------------------ run
    def run(self) -> BidderStats:
        k, agent = self.keys, self.agent_id
        with open_session(self.zenoh) as session:
            self._session = session
            bid_pub = session.declare_publisher(k.bid(agent), **QOS["bid"].publisher_kwargs())
            streams = [("state", k.state), ("telemetry", k.telemetry(agent)),
                       ("dispatch", k.dispatch(agent)), ("status", k.status),
                       ("error", k.error(agent))]
            if self._holder is not None:
                streams += [("policy", k.policy(agent)), ("ack", k.transition_ack(agent))]
                if self.learning == "strict":
                    streams.append(("action", k.action(agent)))
                self._transition_pub = session.declare_publisher(
                    k.transition(agent), **QOS["transition"].publisher_kwargs())
            subs = [session.declare_subscriber(key, direct(self._cb(stream)))
                    for stream, key in streams]
            response_pub = session.declare_publisher(k.response(agent),
                                                     **QOS["view"].publisher_kwargs())
            if self._holder is not None:
                self._query(session, k.policy(agent), "policy")
                if self.learning == "strict":
                    self._wait_first_weights(session)
                    if not self._holder.residual:
                        self._asker = session.declare_querier(k.action(agent), timeout=1.0)
                if self._asker is None or not self._asker.matching_status.matching:
                    # No trainer here answers ActionQueries (or this bidder acts on weights
                    # anyway): it will run the actor itself, so torch is loaded now, not at
                    # the first act, where its seconds could miss a gate.
                    self._holder.warm()
            # Subscribed (and in strict mode holding weights) first, then announced: the
            # emulator waits for this token before its first interval.
            token = session.liveliness().declare_token(k.alive("bidder", agent))
            self._query(session, k.status, "status")  # a market still waiting for us
            self._query(session, k.telemetry(agent), "telemetry")
            self._query(session, k.state, "state")
            log.info("bidder %s up (market %s)", agent, k.market_id)
            finish_deadline: float | None = None
            up_since = time.monotonic()
            warned = 0
            while not self.stop.is_set():
                if self._epoch is None:
                    silent = time.monotonic() - up_since
                    if silent >= (warned + 1) * self.no_market_s:
                        warned += 1
                        where = ", ".join(self.zenoh.connect) or "(peers on this host)"
                        log.warning("no market heard after %.0f s (connecting to %s): is the "
                                    "emulator running, and are the address and credentials "
                                    "right?", silent, where)
                        if self.exit_on_finish:
                            self.stats.no_market = True
                            break
                if self.exit_on_finish and self.stats.finished:
                    # Transitions the trainer has not acknowledged yet are resent until it
                    # has (or for outbox_drain_s): none is lost to the end of the run.
                    if finish_deadline is None:
                        finish_deadline = time.monotonic() + self.outbox_drain_s
                    if not self._outbox or time.monotonic() > finish_deadline:
                        if self._outbox:
                            log.warning("%d transitions never acknowledged", len(self._outbox))
                        break
                if self._pending is None:
                    self._drain(0.1)
                    if self._outbox:
                        self._resend()
                    continue
                state = self._pending
                tel = self._telemetry_for(state)
                if self._pending is not state:
                    continue
                self._pending = None
                if tel is None:
                    self.stats.bad_input["missing_telemetry"] += 1
                    log.warning("interval %d: no telemetry for interval %d: no bid",
                                state.interval_id, state.interval_id - 1)
                    continue
                if state.gate_closure_unix_s is not None and time.time() > state.gate_closure_unix_s:
                    self.stats.bad_input["state_after_gate_closure"] += 1
                    continue
                assert self._core is not None
                self._observe_last(state)
                self._deciding = state
                bid = msgspec.structs.replace(
                    self._core.act(state, tel, sequence=state.interval_id * SEQUENCE_PER_INTERVAL),
                    participant=self._participant, instance=self._instance)
                bid_pub.put(encode(bid))
                self.stats.decide_s.append(time.perf_counter() - self._pending_since)
                self._check_gate(state)
                self.stats.bids_sent += 1
                self._last_bid_interval = state.interval_id
                for old in [k for k in self._telemetry if k[1] < state.interval_id - 1]:
                    del self._telemetry[old]
                if state.interval_id % RESPONSE_EVERY == 0:
                    self._publish_response(response_pub, state)
            token.undeclare()
            if self._asker is not None:
                self._asker.undeclare()
                self._asker = None
            for s in subs:
                s.undeclare()
            self._drain_at_exit()
        self.stats.bad_input.update(self._shed)
        log.info("bidder %s stopped: %d bids sent", agent, self.stats.bids_sent)
        return self.stats
