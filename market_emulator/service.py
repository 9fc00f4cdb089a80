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

Which bid counts, and how hostile input is kept harmless: :mod:`market_emulator.gate`;
the market's ports (publishers, queryables, the gate's subscriptions), shared with the
feed adapter: :mod:`market_emulator.publisher`.
The emulator journals each cleared interval (``intervals.journal.jsonl``, flushed before
the interval's Dispatch goes out), and resumes a run from it.
"""

from __future__ import annotations

import json
import logging
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import IO

import msgspec
import numpy as np

from foundation.config import ScenarioConfig
from foundation.feasibility import check_bid
from foundation.records import (
    IntervalRecord,
    JournalError,
    append_record,
    atomic_write,
    interval_record,
    journal_stamp,
    read_journal,
    summarize,
)
from gateway.keys import Keys
from gateway.messages import Bid, Clearing, Dispatch, MarketState, MeritOrder, Telemetry
from gateway.session import ZenohConfig
from market_emulator.env import IntervalOutcome, MarketEnv
from market_emulator.gate import LATE_MOST_S, LATE_QUIET_S, BidGate
from market_emulator.publisher import MarketPublisher, market_zenoh, open_market_session
from market_emulator.scenario import Scenario, build_scenario

__all__ = ["EmulatorResult", "EmulatorService", "new_epoch"]

log = logging.getLogger(__name__)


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
class _Open:
    """An interval whose gate is open: its state and telemetry as published."""

    interval_id: int
    state: MarketState
    telemetry: Telemetry
    deadline: float
    """Gate closure on the service's clock."""


class EmulatorService:
    """One market (one battery) over one scenario. :meth:`run` blocks until done or stopped.

    Each interval, in phases: :meth:`_open_gate` (Telemetry and MarketState out, the gate
    open), the gate collects the bid, :meth:`_clear` (the market clears it, the plant
    follows), :meth:`_record` (the row, journaled) and :meth:`_publish_outcome`
    (Dispatch, Clearing, MeritOrder and the recap)."""

    def __init__(self, config: ScenarioConfig, *, zenoh: ZenohConfig | None = None,
                 epoch: str | None = None, stop: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time,
                 journal: Path | None = None, resume: bool = False, controller: str = "",
                 aemo_bids: Path | None = None):
        self.config = config
        self.aemo_bids = aemo_bids
        """A directory to write every bid that counted into, in AEMO's BIDDAYOFFER_D /
        BIDPEROFFER_D layout (``DIR/aemo_bids/``; :mod:`market_emulator.aemo_bids`); None:
        not written."""
        self._aemo = None
        self.controller = controller
        """The bidder's controller, as the run's summary names it ("" when not told)."""
        self.journal = journal
        """Where each cleared interval is appended, flushed (None: nowhere)."""
        self.resume = resume
        """Continue from ``journal``'s records instead of starting afresh."""
        self.failure: str | None = None
        """Why the run stopped early on its own (a journal it cannot write)."""
        svc = config.services
        self.zenoh = market_zenoh(zenoh or svc.zenoh)
        self.keys = Keys(svc.prefix, svc.market_id)
        self.agent_id = svc.agent_id
        self.clock_cfg = svc.clock
        self.epoch = epoch or new_epoch()
        self.stop = stop or threading.Event()
        self._now = clock
        self._wall = wall_clock
        self.gate = BidGate(config, self.keys, self.epoch, clock=clock, stop=self.stop)
        self.gate_to_state_s: list[float] = []
        """Per interval after the first: from gate closure (the bid in) to the next state
        out: the emulator's own time per interval (clear, publish, record)."""
        self._lockstep = self.clock_cfg.mode == "lockstep"

    # ------------------------------------------------------------ run
    def run(self) -> EmulatorResult:
        cfg = self.config
        scenario = build_scenario(cfg)
        env = MarketEnv(scenario, market_id=self.keys.market_id, agent_id=self.agent_id)
        env.reset(seed=cfg.seed)
        self._scenario, self._env = scenario, env
        self._window_s = scenario.interval_hours * 3600.0 / self.clock_cfg.speed
        if self.aemo_bids is not None:
            from market_emulator.aemo_bids import AemoBidWriter, BidUnits

            f, b = cfg.feed, cfg.battery
            self._aemo = AemoBidWriter(
                self.aemo_bids, BidUnits(f.duid_generation, f.duid_load, f.participant_id),
                max_power_mw=max(b.max_discharge_mw, b.max_charge_mw),
                resolution_min=cfg.data.resolution_min)
        self._records = records = self._resumed_records(env)
        self._resumed = len(records)
        self._no_bid = 0
        journal = self._open_journal()
        started = time.perf_counter()
        log.info("emulator %s: epoch %s, %d intervals, %s clock", self.keys.market_id,
                 self.epoch, scenario.n_intervals, self.clock_cfg.mode)
        with open_market_session(self.zenoh) as session, MarketPublisher(
                session, self.keys, self.agent_id, self.epoch, self.gate, self._now) as market:
            self._market = market
            self._start()
            self._t0 = self._gate_closed_at = self._now()
            self._loop(session, journal)
            complete = env.done and self.failure is None
            self._close(journal)
            loop_s = self._now() - self._t0
            market.publish("telemetry", self._telemetry())
            market.recaps.flush()  # (before the status: a watcher then has every interval)
            if self._aemo is not None:
                self._aemo.finish()
            self._status("finished" if complete else "failed")
            # Bids that arrived after the last gate are counted too (and those still on
            # their way: until the bid keys have been quiet for a fifth of a second).
            self.gate.drain_late(session, env.interval_id, quiet_s=LATE_QUIET_S,
                                 most_s=LATE_MOST_S)
        wall = time.perf_counter() - started
        return EmulatorResult(scenario, records, self._summary(wall, loop_s, complete), complete)

    def _loop(self, session, journal: IO[bytes] | None) -> None:
        env = self._env
        opened: _Open | None = None
        while not env.done and not self.stop.is_set():
            gate, opened = opened or self._open_gate(), None
            timed = self.gate.state_to_bid_s
            n_timed = len(timed)
            bid = self.gate.collect(session, gate.interval_id, gate.deadline, self._lockstep)
            bid_ms = timed[-1] * 1e3 if len(timed) > n_timed and bid is not None else None
            self._gate_closed_at = self._now()
            if self.stop.is_set() and bid is None:
                break  # stopped during the gate: this interval is not cleared
            offer, outcome, shadow, violated = self._clear(gate, bid)
            if self._lockstep and not env.done and not self.stop.is_set():
                # The next state first: the bidder plans while this interval is
                # recorded, journaled and published (off the loop's critical path).
                opened = self._open_gate()
            if not self._record(journal, outcome, bid, violated):
                break  # not journaled: not published either (a resume clears it again)
            # (in lockstep the next gate's telemetry is the one after this interval)
            after = opened.telemetry if opened is not None else self._telemetry()
            self._publish_outcome(gate, bid, offer, outcome, shadow, bid_ms, after)
            if not self._lockstep and not env.done:  # real time: wait for the next window
                pause = self._t0 + (len(self._records) - self._resumed) * self._window_s \
                    - self._now()
                if pause > 0:
                    self.stop.wait(pause)

    # ------------------------------------------------------------ phases
    def _resumed_records(self, env: MarketEnv) -> list[IntervalRecord]:
        """The journal's records when resuming (the environment set after them), checked
        against this run: no more intervals than it has, each at this run's interval end
        in turn, each state of energy within this battery (:class:`JournalError` naming
        the first that is not: another run's journal is never stitched on)."""
        if not (self.resume and self.journal is not None and self.journal.exists()):
            return []
        self._check_stamp()
        records = read_journal(self.journal)
        s, b = self._scenario, self.config.battery
        if len(records) > s.n_intervals:
            raise JournalError(f"{self.journal}: {len(records)} intervals, this run has "
                               f"{s.n_intervals}: it is another run's journal")
        for i, r in enumerate(records):
            want = str(np.datetime_as_string(s.interval_end[i], unit="s"))
            if r.interval_end != want:
                raise JournalError(f"{self.journal} line {i + 1}: interval {r.interval_end}, "
                                   f"this run's interval {i} ends {want}: it is another "
                                   "span's journal")
            if not b.soe_min_mwh - 1e-6 <= r.soe_mwh <= b.energy_capacity_mwh + 1e-6:
                raise JournalError(f"{self.journal} line {i + 1}: state of energy "
                                   f"{r.soe_mwh} MWh, outside this battery's "
                                   f"[{b.soe_min_mwh}, {b.energy_capacity_mwh}]: it is "
                                   "another battery's journal")
        if records:
            last = records[-1]
            env.resume_at(len(records), last.soe_mwh, last.clearing_price_aud_per_mwh)
            log.info("emulator: resuming after %d intervals (%s)", len(records),
                     last.interval_end)
        return records

    def _stamp(self) -> dict[str, object]:
        """What this run's journal is written for (see :func:`journal_stamp`)."""
        s = self._scenario
        return {**self.config.fingerprints(),
                "first_interval_end": str(np.datetime_as_string(s.interval_end[0], unit="s")),
                "last_interval_end": str(np.datetime_as_string(s.interval_end[-1], unit="s")),
                "intervals": int(s.n_intervals)}

    def _check_stamp(self) -> None:
        """A journal stamped for another scenario (data, market, battery, accounting or
        span) is refused, naming what differs; one with no stamp (written before stamps
        were) is checked by its records alone, and says so."""
        assert self.journal is not None
        path = journal_stamp(self.journal)
        if not path.exists():
            log.info("emulator: %s has no stamp (%s): checking its records only",
                     self.journal, path.name)
            return
        try:
            stamp = json.loads(path.read_text())
            if not isinstance(stamp, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as exc:
            raise JournalError(f"{path}: unreadable ({exc})") from exc
        differ = [k for k, v in self._stamp().items() if stamp.get(k) != v]
        if differ:
            raise JournalError(f"{self.journal} was written for another scenario (its "
                               f"{', '.join(differ)} differ from this run's): start afresh "
                               "with --overwrite, or resume with the config it was written with")

    def _open_journal(self) -> IO[bytes] | None:
        """The journal, to append to when resuming: a last line cut short by a crash (the
        interval in flight, not resumed) is cut off first, so the next line starts on its
        own."""
        if self.journal is None:
            return None
        self.journal.parent.mkdir(parents=True, exist_ok=True)
        if self.resume and self.journal.exists():
            data = self.journal.read_bytes()
            if data and not data.endswith(b"\n"):
                with self.journal.open("r+b") as f:
                    f.truncate(data.rfind(b"\n") + 1)
                log.warning("emulator: %s ended in a line cut short; removed", self.journal)
        stamp = journal_stamp(self.journal)
        if not (self.resume and stamp.exists()):
            atomic_write(stamp, lambda f: f.write(json.dumps(self._stamp(), indent=1) + "\n"))
        return self.journal.open("ab" if self.resume else "wb", buffering=0)

    @staticmethod
    def _close(journal: IO[bytes] | None) -> None:
        if journal is not None:
            try:
                journal.close()
            except OSError:
                pass

    def _status(self, status: str) -> None:
        self._market.status(status, self._env.interval_id, self._scenario.n_intervals)

    def _start(self) -> None:
        """Announce the market, wait for its bidder (up to the clock's start timeout), run."""
        self._status("waiting")
        wait_s = self.clock_cfg.start_timeout_s
        if wait_s > 0 and not self.gate.wait_for_bidder(wait_s) and not self.stop.is_set():
            log.warning("no bidder %s alive after %.1f s: starting without it", self.agent_id,
                        wait_s)
        self._status("running")

    def _telemetry(self) -> Telemetry:
        return msgspec.structs.replace(self._env.telemetry(), epoch=self.epoch)

    def _open_gate(self) -> _Open:
        """The next interval's Telemetry and MarketState out, its gate open."""
        env = self._env
        telemetry = self._telemetry()
        if self._lockstep:
            deadline, gate_unix = self._now() + self.clock_cfg.gate_timeout_s, None
        else:
            deadline = self._t0 + (len(self._records) - self._resumed + 1) * self._window_s
            gate_unix = self._wall() + (deadline - self._now())
        state = msgspec.structs.replace(env.market_state(), epoch=self.epoch,
                                        gate_closure_unix_s=gate_unix)
        self._market.publish("telemetry", telemetry)
        self._market.publish("state", state)
        self.gate.open(state, telemetry, self._scenario.energy_hours)
        if len(self._records) > self._resumed:
            self.gate_to_state_s.append(self._now() - self._gate_closed_at)
        return _Open(env.interval_id, state, telemetry, deadline)

    def _clear(self, gate: _Open, bid: Bid | None
               ) -> tuple[Bid | None, IntervalOutcome, tuple[float, float] | None, bool]:
        """Clear the interval with the bid that counts: (the offer applied, the outcome,
        the bid's shadow request cleared alone and not applied, whether the offer broke a
        limit: the market's own audit of the bidder's shield)."""
        offer = None if bid is None or bid.abstain else bid
        self._no_bid += bid is None
        violated = check_bid(self.config.battery, self._scenario.energy_hours, offer,
                             gate.state, gate.telemetry).any
        shadow = self._env.shadow(bid) if bid is not None else None
        return offer, self._env.step_bid(offer), shadow, violated

    def _record(self, journal: IO[bytes] | None, outcome: IntervalOutcome, bid: Bid | None,
                violated: bool) -> bool:
        """The interval's row, appended to the journal (flushed) before its Dispatch goes
        out. A journal that cannot be written (a full disk) stops the run: that interval is
        dropped from the records and never published, the line's fragment is cut off, and
        what was journaled before is kept (False)."""
        record = interval_record(outcome, bid, violation_after_shield=violated,
                                 bidder=self.gate.bidder_of(bid))
        if journal is not None:
            at = journal.tell()
            try:
                append_record(journal, record)
            except OSError as exc:
                self.failure = f"cannot append to {self.journal}: {exc.strerror}"
                log.error("emulator: %s: stopping before interval %s is published",
                          self.failure, record.interval_end)
                self.stop.set()
                self._no_bid -= bid is None
                try:  # the fragment the failed write may have left
                    journal.truncate(at)
                except OSError:
                    pass  # the next --resume cuts it off
                return False
        self._records.append(record)
        return True

    def _publish_outcome(self, gate: _Open, bid: Bid | None, offer: Bid | None,
                         outcome: IntervalOutcome, shadow: tuple[float, float] | None,
                         bid_ms: float | None, telemetry_after: Telemetry) -> None:
        """The interval's Dispatch (with the shadow request's outcome), its Clearing and
        MeritOrder, and its recap for watchers."""
        k, t, c = self.keys, gate.interval_id, outcome.clearing
        reason = ("no bid" if bid is None else "abstained" if bid.abstain
                  else outcome.rejected or "")
        dispatch = Dispatch(
            market_id=k.market_id, epoch=self.epoch, agent_id=self.agent_id, interval_id=t,
            dispatched_power_mw=c.battery_dispatch_mw,
            clearing_price_aud_per_mwh=c.price_aud_per_mwh,
            revenue_aud=outcome.revenue_aud, accepted=not reason, reason=reason,
            shadow_dispatched_mw=shadow[0] if shadow else None,
            shadow_revenue_aud=shadow[1] if shadow else None)
        self._market.publish("dispatch", dispatch)
        clearing, merit = self._publish_clearing(
            t, self._records[-1].interval_end, outcome,
            offer if outcome.bid is not None else None, bid_ms)
        self._market.recap(gate.state, bid, dispatch, telemetry_after, clearing, merit)
        if self._aemo is not None and offer is not None and outcome.bid is not None:
            self._aemo.add(offer, datetime.fromisoformat(self._records[-1].interval_end),
                           floor_aud_per_mwh=gate.state.price_floor_aud_per_mwh,
                           cap_aud_per_mwh=gate.state.price_cap_aud_per_mwh)

    def _publish_clearing(self, t: int, interval_end: str, outcome: IntervalOutcome,
                          battery: Bid | None, bid_ms: float | None
                          ) -> tuple[Clearing, MeritOrder]:
        """Interval ``t``'s Clearing and MeritOrder (market-wide, for the view and others),
        returned for the interval's recap."""
        k, c, scenario = self.keys, outcome.clearing, self._scenario
        clearing = Clearing(
            market_id=k.market_id, epoch=self.epoch, interval_id=t, interval_end=interval_end,
            clearing_price_aud_per_mwh=c.price_aud_per_mwh, demand_mw=outcome.demand_mw,
            dispatched_total_mw=float(c.offer_dispatch_mw.sum()) + max(c.battery_dispatch_mw, 0.0),
            unserved_mw=c.unserved_mw, state_to_bid_ms=bid_ms)
        self._market.publish("clearing", clearing)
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
        self._market.publish("merit_order", merit)
        return clearing, merit

    def _summary(self, wall_s: float, loop_s: float, complete: bool) -> dict[str, object]:
        """The run's summary: :func:`foundation.records.summarize` of its rows (as the
        in-process run's) plus the service's counts."""
        cfg, scenario, env, records = self.config, self._scenario, self._env, self._records
        k = self.keys
        extra: dict[str, object] = {
            "wall_time_s": wall_s,
            "complete": complete,
            "resumed_after_intervals": self._resumed,
            "service": {
                "epoch": self.epoch,
                "clock": self.clock_cfg.mode,
                "market_id": k.market_id,
                "agent_id": self.agent_id,
                **self.gate.counts(),
                "intervals_without_bid": self._no_bid,
                "state_to_bid_ms": _percentiles(self.gate.state_to_bid_s),
                "gate_to_next_state_ms": _percentiles(self.gate_to_state_s),
                "intervals_per_s": (len(records) - self._resumed) / loop_s if loop_s > 0
                else 0.0,
                "bid_rule": "the last valid bid before gate closure (lockstep: the first "
                            "valid bid closes the gate)",
            },
            "mpc_failures": int(sum(1 for r in records if r.controller_failed)),
        }
        if scenario.faithful:
            extra["faithful_soe_clip_events"] = env.plant.clip_events
            extra["faithful_soe_clipped_mwh"] = env.plant.clipped_mwh
        return summarize(records, scenario=cfg.name, controller=self.controller,
                         accounting=cfg.accounting, interval_hours=scenario.interval_hours,
                         seed=cfg.seed, cap_aud_per_mwh=scenario.cap_aud_per_mwh, extra=extra)


def _percentiles(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {}
    import numpy as np

    ms = np.asarray(values_s) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()), "n": int(ms.size)}
