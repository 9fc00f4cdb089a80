"""The live-view process (``pricemaker view``): gateway keys in, Rerun out.

Inputs (subscriptions, read-only): ``recap`` (batches of intervals, each its state, bid,
dispatch, telemetry and clearing, and the last one's merit order,
:class:`gateway.messages.RecapBatch`), ``status``, ``error/*`` of the market;
``agent/*/metrics``, ``agent/*/policy_published``, ``agent/*/response``; liveliness
``alive/**``. Not the keys the loop waits on (state, bids, dispatch, telemetry, the
weights): a subscriber of those would be on the loop's critical path, and a stalled one
would hold their publishers; nor the market's clearing and merit order, which the
batches carry (one message and one wake-up per twentieth of a second, not three per
interval).
Outputs: one Rerun recording (see :mod:`viewer.sink` for where it goes). Publishes
nothing.

Never in the way: every subscription is a Zenoh ring buffer, so Zenoh's receiving thread
hands a sample over without ever waiting for Python; when the view falls behind, the
oldest samples are overwritten (counted as ``missed`` from the holes in interval ids)
and the publishers never feel it. The view wakes once every ``flush_s``, takes in what
the buffers hold and writes it to Rerun in one batch (it drew nothing in between, so
there was nothing to take in early: each wake-up is CPU that a busy 2-core machine
takes from the loop); a Rerun error is counted, never raised.
"""

from __future__ import annotations

import csv
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from foundation.config import ScenarioConfig
from gateway.keys import Keys
from gateway.session import ZenohConfig, open_session
from viewer.blueprint import blueprint
from viewer.model import PRICE_RANGE, ViewModel, price_range_for
from viewer.sink import RerunSink, RerunTarget

__all__ = ["ViewService", "ViewSummary", "read_baseline"]

log = logging.getLogger(__name__)


@dataclass
class ViewSummary:
    samples: int = 0
    rows_sent: int = 0
    flushes: int = 0
    missed: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    sink_errors: int = 0
    epochs: int = 0
    target: str = ""
    web_url: str | None = None
    cpu_s: float = 0.0
    """CPU time of the whole process (all its threads, Rerun's too) from its ready
    signal to the end of its run: what the view takes from the loop it watches."""
    wakeups: int = 0
    """Times the view's loop woke (to take in samples, write, or check for the end)."""


def read_baseline(path: Path) -> list[float]:
    """The per-interval revenue of an earlier run's ``intervals.csv``."""
    with path.open(newline="") as f:
        return [float(r["revenue_aud"]) for r in csv.DictReader(f)]


class Ending:
    """When a view run with ``exit_on_finish`` is over: the market has finished, no
    trainer holds its token (a trainer publishes its final weights as it stops, after the
    market's finish; but one that serves on is not waited for past ``trainer_wait_s``),
    then ``grace_s`` more for the streams of lower priority that may trail (merit order,
    metrics, those weights), ending at a poll that brought nothing. Times are the
    caller's clock."""

    def __init__(self, grace_s: float, trainer_wait_s: float) -> None:
        self.grace_s = grace_s
        self.trainer_wait_s = trainer_wait_s
        self._finished_at: float | None = None
        self._settled_at: float | None = None

    def over(self, now: float, *, finished: bool, trainer: bool, got: int) -> bool:
        if not finished:
            self._finished_at = self._settled_at = None  # (a new epoch began)
            return False
        if self._finished_at is None:
            self._finished_at = now
        if trainer and now - self._finished_at < self.trainer_wait_s:
            self._settled_at = None
            return False
        if self._settled_at is None:
            self._settled_at = now
        return now - self._settled_at >= self.grace_s and not got


class ViewService:
    """Subscribe, model, write to Rerun until stopped (or the market finishes)."""

    def __init__(self, config: ScenarioConfig, target: RerunTarget, *,
                 zenoh: ZenohConfig | None = None, stop: threading.Event | None = None,
                 label: str = "running", exit_on_finish: bool = False,
                 baseline: Path | None = None, flush_s: float = 1.0,
                 ring_capacity: int = 1 << 14, ready_file: Path | None = None,
                 finish_grace_s: float = 1.0, trainer_wait_s: float = 10.0,
                 window: int = 0, web_listen: str = "127.0.0.1",
                 price_range: tuple[float, float] | None = None, learning: bool = True,
                 supervisor: str = "") -> None:
        svc = config.services
        self.web_listen = web_listen
        m = config.market
        self.price_range = price_range or (
            price_range_for(o.price_aud_per_mwh for o in m.offers)
            if m.other_players == "fixed" else PRICE_RANGE)
        """The price panel's range: given, or the fixed offers' span, or real prices'."""
        self.learning = learning
        self.supervisor = supervisor
        self.battery = config.battery
        self.window = window
        self.keys = Keys(svc.prefix, svc.market_id)
        self.agent_id = svc.agent_id
        self.zenoh = zenoh or svc.zenoh
        self.target = target
        self.stop = stop or threading.Event()
        self.label = label
        self.exit_on_finish = exit_on_finish
        self.baseline = baseline
        self.flush_s = flush_s
        self.ring_capacity = ring_capacity
        self.ready_file = ready_file
        self.finish_grace_s = finish_grace_s
        self.trainer_wait_s = trainer_wait_s
        self.summary = ViewSummary(target=" ".join(target.words()))

    def _keys(self) -> list[str]:
        # The market's recaps of the intervals (their state, bid, dispatch, telemetry and
        # clearing, in batches), not those keys themselves: each subscriber of a key the
        # loop waits on is one more copy of every such message on its critical path (the
        # view cost the MPC loop 22 % that way, 5-13 % with an interval's three messages
        # each on its own key).
        k, p = self.keys, self.keys.prefix
        m = f"{p}/market/{k.market_id}"
        # Nor the weights (``policy``): they travel with congestion control "block", so a
        # view that stalls (hung, swapped out) would hold the trainer's put once its
        # socket buffers were full, and the strict loop with it (measured: gates missed,
        # the run's revenue changed). The trainer's notice of each version published is
        # what the view draws.
        return [k.recap, k.status, f"{m}/error/*", f"{p}/agent/*/metrics",
                f"{p}/agent/*/policy_published", f"{p}/agent/*/response"]

    def run(self) -> ViewSummary:
        import zenoh

        model = ViewModel(self.keys, agent_id=self.agent_id, label=self.label,
                          price_range=self.price_range, supervisor=self.supervisor)
        if self.baseline is not None:
            label = self.baseline.parent.name or "baseline"
            try:
                model.baseline(label, read_baseline(self.baseline))
            except (OSError, KeyError, ValueError) as exc:
                log.warning("view: baseline %s not shown: %s", self.baseline, exc)
        ring = zenoh.handlers.RingChannel
        with open_session(self.zenoh) as session:
            # Subscribe first: the ring buffers hold what arrives while Rerun sets up (a
            # viewer URL that does not answer takes Rerun seconds).
            subs = [session.declare_subscriber(key, ring(self.ring_capacity))
                    for key in self._keys()]
            alive = session.liveliness().declare_subscriber(
                f"{self.keys.prefix}/alive/**", ring(1024), history=True)
            token = session.liveliness().declare_token(self.keys.alive("view", self.label))
            # Rerun's import and the layout before saying ready (a launcher starts the loop
            # then: they were a quarter of the view's samples, competing with the loop's
            # first seconds); connecting after (a viewer URL that does not answer takes
            # Rerun seconds, which the ring buffers bridge).
            layout = blueprint(self.keys, self.agent_id, self.label, battery=self.battery,
                               window=self.window, price_range=self.price_range,
                               learning=self.learning, recording=self.target.kind == "save")
            if self.ready_file is not None:
                self.ready_file.write_text("ready\n")
            cpu_at_ready = time.process_time()
            sink = RerunSink(self.target, recording_name=self.label, blueprint=layout,
                             bind=self.web_listen,
                             battery_mw=max(self.battery.max_discharge_mw,
                                            self.battery.max_charge_mw))
            self.summary.web_url = getattr(sink, "web_url", None)
            log.info("view %s: subscribed to %d keys, writing to %s", self.label,
                     len(subs), self.summary.target)
            last_flush = time.monotonic()
            ending = Ending(self.finish_grace_s, self.trainer_wait_s)
            seen_epoch = False
            while not self.stop.is_set():
                self.summary.wakeups += 1
                got = 0
                for sub in subs:
                    for _ in range(self.ring_capacity):  # bounded: a flooded key cannot hold it
                        s = sub.try_recv()
                        if s is None:
                            break
                        model.ingest(str(s.key_expr), s.payload.to_bytes())
                        got += 1
                if model.latest_interval > 0 and not seen_epoch:
                    seen_epoch = True
                    log.info("view %s: the market is running (epoch %s, interval %d)",
                             self.label, model.epoch, model.latest_interval)
                while (a := alive.try_recv()) is not None:
                    model.alive(str(a.key_expr), a.kind == zenoh.SampleKind.PUT)
                now = time.monotonic()
                if now - last_flush >= self.flush_s:
                    self._write(sink, model)
                    last_flush = now
                if self.exit_on_finish and ending.over(now, finished=model.finished,
                                                       trainer=model.running("trainer"),
                                                       got=got):
                    break
                # Nothing is drawn before the next flush, so nothing is taken in before it
                # either: the ring buffers hold what arrives meanwhile. One wake-up a
                # flush, not one every few milliseconds. Once the market has finished,
                # the end is a grace with nothing new: looked for ten times a flush.
                wait = last_flush + self.flush_s - time.monotonic()
                if model.finished:
                    wait = min(wait, self.flush_s / 10)
                if wait > 0:
                    self.stop.wait(wait)
            self._write(sink, model)
            token.undeclare()
            alive.undeclare()
            for s in subs:
                s.undeclare()
        sink.close()
        self.summary.cpu_s = time.process_time() - cpu_at_ready
        st = model.stats
        self.summary.samples = st.samples
        self.summary.missed = dict(st.missed)
        self.summary.rejected = dict(st.rejected)
        self.summary.epochs = st.epochs
        self.summary.sink_errors = sink.errors
        return self.summary

    def _write(self, sink: RerunSink, model: ViewModel) -> None:
        self.summary.rows_sent += sink.write(model)
        self.summary.flushes += 1
