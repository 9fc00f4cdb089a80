"""The emulator service: the market's clock, clearing and the battery plant, on Zenoh.

Inputs:  ``<p>/market/<m>/bid/*`` (Bid), liveliness of ``<p>/alive/bidder/<m>/*``.
Outputs: ``state``, ``status``, ``clearing``, ``dispatch/<agent>``, ``merit_order`` and
         ``recap`` (RecapBatch, for watchers) (market keys),
         ``<p>/asset/<agent>/telemetry``, ``error/<agent>`` (rejections); queryables on
         ``state`` and ``telemetry`` answer the latest of each (a bidder that missed a
         sample, or just started, asks).

Each interval: publish the plant's Telemetry (state of energy after the last interval),
then MarketState; collect bids until gate closure; clear; record the row (journal);
publish Dispatch, Clearing and MeritOrder. In lockstep the next interval's Telemetry and
MarketState go out as soon as this one is cleared, before its record and messages, so
that the bidder plans while the market does its bookkeeping. The rows and the summary
are those of ``pricemaker simulate`` (the same :func:`foundation.records.interval_record`),
plus the service's counts. A bid that asks
for a shadow clearing (``BidInfo.shadow_*``: a learner's counterfactual) gets it in its
Dispatch: that second bid cleared alone on the same interval, never applied.

Which bid counts, and how hostile input is kept harmless: :mod:`market_emulator.gate`.
The emulator journals each cleared interval (``intervals.journal.jsonl``, flushed before
the interval's Dispatch goes out), and resumes a run from it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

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
    RECAP_EVERY_S,
    RECAP_MOST,
    Bid,
    Clearing,
    Dispatch,
    IntervalRecap,
    MarketState,
    MarketStatus,
    MeritOrder,
    RecapBatch,
    Telemetry,
    encode,
)
from gateway.session import QOS, ZenohConfig, direct, open_session
from market_emulator.env import MarketEnv
from market_emulator.gate import BidGate
from market_emulator.scenario import Scenario, build_scenario

__all__ = ["EmulatorResult", "EmulatorService", "RecapBatcher", "new_epoch"]

log = logging.getLogger(__name__)


class RecapBatcher:
    """A market's recaps for watchers, gathered into :class:`RecapBatch` messages: a
    batch goes out once ``every_s`` have passed since the last one (so the first interval,
    and every interval of a slow clock, at once), when it holds ``most``, and on
    :meth:`flush` (the end of a run).

    Each recap and clearing is encoded as it is added and a batch is spliced from those
    pieces (``msgspec.Raw``) when it goes out: encoding a whole batch at once took the
    market's loop 0.8 ms every twentieth of a second (about one interval's time at a
    thousand a second, on the critical path whenever the bidder was quicker), where one
    interval's recap takes a fiftieth of that, while the bidder decides."""

    def __init__(self, pub, now: Callable[[], float], every_s: float = RECAP_EVERY_S,
                 most: int = RECAP_MOST):
        self.pub = pub
        self.now = now
        self.every_s = every_s
        self.most = most
        self.sent = 0
        """Batches sent."""
        self._recaps: list[msgspec.Raw] = []
        self._clearings: list[msgspec.Raw] = []
        self._merit: MeritOrder | None = None
        self._sent_at = -math.inf

    def add(self, recap: IntervalRecap | None, clearing: Clearing | None = None,
            merit_order: MeritOrder | None = None) -> None:
        """An interval's recap, Clearing and MeritOrder (a feed's observed-only first
        interval has a Clearing alone)."""
        if recap is not None:
            self._recaps.append(msgspec.Raw(encode(recap)))
        if clearing is not None:
            self._clearings.append(msgspec.Raw(encode(clearing)))
        if merit_order is not None:
            self._merit = merit_order  # (only the latest goes out: encoded then)
        if max(len(self._recaps), len(self._clearings)) >= self.most or \
                self.now() - self._sent_at >= self.every_s:
            self.flush()

    def flush(self) -> None:
        if self._recaps or self._clearings:
            # The pieces stand where the typed fields would: the same JSON as encoding the
            # messages themselves (tests/market_emulator/test_recap_batcher.py checks it).
            self.pub.put(encode(RecapBatch(recaps=tuple(self._recaps),  # type: ignore[arg-type]
                                           clearings=tuple(self._clearings),  # type: ignore[arg-type]
                                           merit_order=self._merit)))
            self.sent += 1
        self._recaps, self._clearings, self._merit = [], [], None
        self._sent_at = self.now()


MAX_RX_BYTES = 64 * 1024
"""The largest message the market's Zenoh session reassembles (its inputs are bids)."""


def new_epoch() -> str:
    """A fresh run id: unique across restarts and hosts."""
    return f"{int(time.time())}-{uuid.uuid4().hex[:8]}"


@dataclass
class EmulatorResult:
    scenario: Scenario
    records: list[IntervalRecord]
    summary: dict[str, object]
    complete: bool


class EmulatorService:
    """One market (one battery) over one scenario. :meth:`run` blocks until done or stopped."""

    def __init__(self, config: ScenarioConfig, *, zenoh: ZenohConfig | None = None,
                 epoch: str | None = None, stop: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time,
                 journal: Path | None = None, resume: bool = False, controller: str = ""):
        self.config = config
        self.controller = controller
        """The bidder's controller, as the run's summary names it ("" when not told)."""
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
        self.gate = BidGate(config, self.keys, self.epoch, clock=clock, stop=self.stop)
        self._latest: dict[str, bytes] = {}
        self._latest_lock = threading.Lock()
        self.gate_to_state_s: list[float] = []
        """Per interval after the first: from gate closure (the bid in) to the next state
        out: the emulator's own time per interval (clear, publish, record)."""

    # ------------------------------------------------------------ zenoh callbacks
    def _on_query(self, query) -> None:
        key = str(query.key_expr)
        with self._latest_lock:
            payload = self._latest.get(key)
        if payload is not None:
            query.reply(key, payload)

    # ------------------------------------------------------------ run
    def _session(self):  # -> zenoh.Session
        """The market's Zenoh session, on Zenoh's own pools of threads: the market takes in
        what anyone publishes on its keys (``gateway.session.open_session`` says why)."""
        return open_session(self.zenoh, runtime="zenoh-default")

    def _join(self, session) -> tuple[dict[str, object], list]:
        """The market's side of a session: a publisher per market key, the bid and
        bidder-liveliness subscriptions, the queryables and the liveliness token (give
        the list to :meth:`_leave`)."""
        k, agent = self.keys, self.agent_id
        market = QOS["market"].publisher_kwargs()
        pubs = {name: session.declare_publisher(key, **market) for name, key in (
            ("state", k.state), ("status", k.status), ("clearing", k.clearing),
            ("dispatch", k.dispatch(agent)), ("telemetry", k.telemetry(agent)))}
        pubs["recap"] = session.declare_publisher(k.recap, **QOS["view"].publisher_kwargs())
        self._recaps = RecapBatcher(pubs["recap"], self._now)
        subs = [session.declare_subscriber(k.bids, direct(self.gate.on_bid)),
                session.liveliness().declare_subscriber(k.alive_all("bidder"), self.gate.on_alive,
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

    def _publish_clearing(self, pubs: dict, t: int, interval_end: str, outcome,
                          battery: Bid | None, bid_ms: float | None,
                          scenario: Scenario) -> tuple[Clearing, MeritOrder]:
        """Interval ``t``'s Clearing and MeritOrder (market-wide, for the view and others),
        returned for the interval's recap."""
        k, c = self.keys, outcome.clearing
        clearing = Clearing(
            market_id=k.market_id, epoch=self.epoch, interval_id=t, interval_end=interval_end,
            clearing_price_aud_per_mwh=c.price_aud_per_mwh, demand_mw=outcome.demand_mw,
            dispatched_total_mw=float(c.offer_dispatch_mw.sum()) + max(c.battery_dispatch_mw, 0.0),
            unserved_mw=c.unserved_mw, state_to_bid_ms=bid_ms)
        self._publish(pubs["clearing"], k.clearing, clearing)
        offer_prices, offer_mws = scenario.stack(t)
        merit = MeritOrder(
            market_id=k.market_id, epoch=self.epoch, interval_id=t, interval_end=interval_end,
            offer_price_aud_per_mwh=tuple(np.asarray(offer_prices, float).tolist()),
            offer_mw=tuple(np.asarray(offer_mws, float).tolist()),
            offer_dispatched_mw=tuple(c.offer_dispatch_mw.tolist()),
            demand_mw=scenario.served_mw(t),
            clearing_price_aud_per_mwh=c.price_aud_per_mwh,
            battery_price_aud_per_mwh=battery.price_aud_per_mwh if battery else None,
            battery_power_mw=battery.power_mw if battery else 0.0,
            battery_dispatched_mw=c.battery_dispatch_mw)
        self._publish(pubs["merit_order"], k.merit_order, merit)
        return clearing, merit

    def _publish_recap(self, state: MarketState, bid: Bid | None, dispatch: Dispatch,
                       telemetry_after: Telemetry, clearing: Clearing | None = None,
                       merit_order: MeritOrder | None = None) -> None:
        """A recorded interval's IntervalRecap (with its Clearing and MeritOrder), for
        watchers, into the next RecapBatch (best effort, not kept for queries): the
        emulator's and the feed's."""
        self._recaps.add(IntervalRecap(state=state, bid=bid, dispatch=dispatch,
                                       telemetry=telemetry_after), clearing, merit_order)

    def run(self) -> EmulatorResult:
        cfg = self.config
        scenario = build_scenario(cfg)
        env = MarketEnv(scenario, market_id=self.keys.market_id, agent_id=self.agent_id)
        env.reset(seed=cfg.seed)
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
        with self._session() as session:
            pubs, declared = self._join(session)
            pubs["merit_order"] = session.declare_publisher(k.merit_order,
                                                            **QOS["view"].publisher_kwargs())

            def status(s: str) -> None:
                self._publish(pubs["status"], k.status, MarketStatus(
                    market_id=k.market_id, epoch=self.epoch, status=s,
                    next_interval_id=env.interval_id, intervals=scenario.n_intervals))

            status("waiting")
            if self.clock_cfg.start_timeout_s > 0 and not self.gate.wait_for_bidder(
                    self.clock_cfg.start_timeout_s):
                if not self.stop.is_set():
                    log.warning("no bidder %s alive after %.1f s: starting without it", agent,
                                self.clock_cfg.start_timeout_s)
            status("running")
            t0 = self._now()
            gate_closed_at = t0

            def open_gate() -> tuple[int, object, object, float]:
                """The next interval's Telemetry and MarketState out, its gate open."""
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
                self.gate.open(state, telemetry, scenario.energy_hours)
                if len(records) > resumed:
                    self.gate_to_state_s.append(self._now() - gate_closed_at)
                return env.interval_id, state, telemetry, deadline

            opened = None
            while not env.done and not self.stop.is_set():
                t, state, telemetry, deadline = opened or open_gate()
                opened = None
                timed = self.gate.state_to_bid_s
                n_timed = len(timed)
                bid = self.gate.collect(session, t, deadline, lockstep)
                bid_ms = timed[-1] * 1e3 if len(timed) > n_timed and bid is not None else None
                gate_closed_at = self._now()
                if self.stop.is_set() and bid is None:
                    break  # stopped during the gate: this interval is not cleared
                offer = None if bid is None or bid.abstain else bid
                no_bid += bid is None
                after = check_bid(cfg.battery, scenario.energy_hours, offer, state, telemetry)
                shadow = env.shadow(bid) if bid is not None else None  # cleared alone, not applied
                outcome = env.step_bid(offer)
                if lockstep and not env.done and not self.stop.is_set():
                    # The next state first: the bidder plans while this interval is
                    # recorded, journaled and published (off the loop's critical path).
                    opened = open_gate()
                records.append(interval_record(outcome, bid, violation_after_shield=after.any))
                if journal is not None:
                    try:
                        append_record(journal, records[-1])
                    except OSError as exc:  # a full disk: stop here, what is cleared is kept
                        self.failure = f"cannot append to {self.journal}: {exc.strerror}"
                        log.error("emulator: %s: stopping", self.failure)
                        self.stop.set()
                c = outcome.clearing
                reason = ("no bid" if bid is None else "abstained" if bid.abstain
                          else outcome.rejected or "")
                dispatch = Dispatch(
                    market_id=k.market_id, epoch=self.epoch, agent_id=agent, interval_id=t,
                    dispatched_power_mw=c.battery_dispatch_mw,
                    clearing_price_aud_per_mwh=c.price_aud_per_mwh,
                    revenue_aud=outcome.revenue_aud, accepted=not reason, reason=reason,
                    shadow_dispatched_mw=shadow[0] if shadow else None,
                    shadow_revenue_aud=shadow[1] if shadow else None)
                self._publish(pubs["dispatch"], k.dispatch(agent), dispatch)
                clearing, merit = self._publish_clearing(
                    pubs, t, records[-1].interval_end, outcome,
                    offer if outcome.bid is not None else None, bid_ms, scenario)
                # (in lockstep the next gate's telemetry is the one after this interval)
                after_tel = opened[2] if opened is not None else msgspec.structs.replace(
                    env.telemetry(), epoch=self.epoch)
                self._publish_recap(state, bid, dispatch, after_tel, clearing, merit)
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
            self._recaps.flush()  # (before the status: a watcher then has every interval)
            status("finished" if complete else "failed")
            # Bids that arrived after the last gate are counted too.
            self.gate.drain_late(session, env.interval_id)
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
                **self.gate.counts(),
                "intervals_without_bid": no_bid,
                "state_to_bid_ms": _percentiles(self.gate.state_to_bid_s),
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
        summary = summarize(records, scenario=cfg.name, controller=self.controller,
                            accounting=cfg.accounting, interval_hours=scenario.interval_hours,
                            seed=cfg.seed,
                            cap_aud_per_mwh=scenario.cap_aud_per_mwh, extra=extra)
        return EmulatorResult(scenario, records, summary, complete)


def _percentiles(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {}
    import numpy as np

    ms = np.asarray(values_s) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()), "n": int(ms.size)}
