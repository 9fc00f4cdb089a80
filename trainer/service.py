"""The trainer service: learns from the bidder's transitions, publishes its weights.

Inputs:  ``<p>/agent/<agent>/transition`` (Transition).
Outputs: ``<p>/agent/<agent>/policy`` (PolicyWeights; also a queryable answering the
         latest, for late joiners), ``transition_ack`` (TransitionAck), ``metrics``
         (TrainingMetrics), liveliness ``<p>/alive/trainer/<m>/<agent>``.

Each new transition is learned once (deduplicated on (epoch, interval id), across
restarts too: the set is in the checkpoint) and the weights are published every
``publish_every`` updates (strict mode: every update, and the bidder waits for them). A
transition that fails validation is counted and dropped. Checkpoints are written every
``checkpoint_every`` updates, at least every ``checkpoint_s`` seconds while learning, and
on exit; a restarted trainer resumes from the last one. A transition is acknowledged
only once a checkpoint holds it (at once when there is no checkpoint file): until then
the bidder keeps it in its outbox and resends it, so a trainer killed between two
checkpoints loses nothing, and counts nothing twice.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from gateway.keys import Keys
from gateway.messages import (
    MessageError,
    TrainingMetrics,
    Transition,
    TransitionAck,
    decode,
    encode,
)
from gateway.session import QOS, ZenohConfig, open_session
from pricemaker.config import ScenarioConfig
from trainer.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from trainer.supervised_ac import SupervisedAC, transition_tensordict
from trainer.weights import encode_weights

__all__ = ["TrainerService", "TrainerStats"]

log = logging.getLogger(__name__)


@dataclass
class TrainerStats:
    learned: int = 0
    duplicates: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    resumed_version: int | None = None
    update_s: list[float] = field(default_factory=list)


class TrainerService:
    def __init__(self, config: ScenarioConfig, *, zenoh: ZenohConfig | None = None,
                 stop: threading.Event | None = None, publish_every: int = 1,
                 checkpoint: Path | None = None, checkpoint_every: int = 500,
                 checkpoint_s: float = 1.0):
        self.config = config
        svc = config.services
        self.zenoh = zenoh or svc.zenoh
        self.keys = Keys(svc.prefix, svc.market_id)
        self.agent_id = svc.agent_id
        self.stop = stop or threading.Event()
        self.publish_every = max(1, publish_every)
        self.checkpoint = checkpoint
        self.checkpoint_every = checkpoint_every
        self.checkpoint_s = checkpoint_s
        self.stats = TrainerStats()
        self._inbox: queue.Queue[bytes] = queue.Queue(100_000)
        self._latest: bytes | None = None
        self._lock = threading.Lock()

    def _on_query(self, query) -> None:
        with self._lock:
            payload = self._latest
        if payload is not None:
            query.reply(str(query.key_expr), payload)

    def run(self) -> TrainerStats:
        cfg = self.config
        k, agent = self.keys, self.agent_id
        learner = SupervisedAC(cfg.supervised_ac, seed=cfg.seed)
        learned: set[tuple[str, int]] = set()
        if self.checkpoint is not None and self.checkpoint.exists():
            try:
                learned = load_checkpoint(self.checkpoint, learner)
                self.stats.resumed_version = learner.version
                log.info("resumed from %s at version %d", self.checkpoint, learner.version)
            except CheckpointError as exc:
                log.error("%s: starting afresh", exc)
        epoch = ""
        with open_session(self.zenoh) as session:
            weights_pub = session.declare_publisher(
                k.policy(agent), **QOS["weights"].publisher_kwargs())
            ack_pub = session.declare_publisher(k.transition_ack(agent),
                                                **QOS["market"].publisher_kwargs())
            metrics_pub = session.declare_publisher(k.metrics(agent),
                                                    **QOS["metrics"].publisher_kwargs())
            sub = session.declare_subscriber(
                k.transition(agent), lambda s: self._inbox.put(s.payload.to_bytes()))
            queryable = session.declare_queryable(k.policy(agent), self._on_query)

            def publish() -> None:
                payload = encode(encode_weights(learner, agent, epoch))
                with self._lock:
                    self._latest = payload
                weights_pub.put(payload)

            unacked: list[Transition] = []

            def ack(msgs: list[Transition]) -> None:
                for m in msgs:
                    ack_pub.put(encode(TransitionAck(agent_id=agent, epoch=m.epoch,
                                                     interval_id=m.interval_id,
                                                     policy_version=learner.version)))

            last_checkpoint = time.monotonic()

            def checkpoint() -> None:
                nonlocal last_checkpoint
                if self.checkpoint is not None:
                    save_checkpoint(self.checkpoint, learner, learned)
                ack(unacked)
                unacked.clear()
                last_checkpoint = time.monotonic()

            publish()  # version 0 (or the resumed one): a bidder can act at once
            token = session.liveliness().declare_token(k.alive("trainer", agent))
            started = time.perf_counter()
            while not self.stop.is_set():
                try:
                    payload = self._inbox.get(timeout=0.1)
                except queue.Empty:
                    if unacked and time.monotonic() - last_checkpoint >= self.checkpoint_s:
                        checkpoint()
                    continue
                try:
                    msg = decode(payload, Transition)
                except MessageError as exc:
                    self.stats.rejected["decode"] += 1
                    log.warning("transition rejected: %s", exc)
                    continue
                if msg.agent_id != agent:
                    self.stats.rejected["wrong_agent"] += 1
                    continue
                key = (msg.epoch, msg.interval_id)
                if key in learned:
                    self.stats.duplicates += 1
                    if all((m.epoch, m.interval_id) != key for m in unacked):
                        ack([msg])  # already durable: the ack was lost
                else:
                    t0 = time.perf_counter()
                    u = learner.learn(transition_tensordict(msg))
                    self.stats.update_s.append(time.perf_counter() - t0)
                    learned.add(key)
                    epoch = msg.epoch
                    self.stats.learned += 1
                    if learner.version % self.publish_every == 0:
                        publish()
                    elapsed = time.perf_counter() - started
                    metrics_pub.put(encode(TrainingMetrics(
                        agent_id=agent, version=learner.version,
                        supervised_loss=u.supervised_loss, critic_loss=u.critic_loss,
                        delta=u.delta, value=u.value,
                        updates_per_s=self.stats.learned / elapsed if elapsed > 0 else 0.0)))
                    unacked.append(msg)
                    if (self.checkpoint is None or learner.version % self.checkpoint_every == 0
                            or time.monotonic() - last_checkpoint >= self.checkpoint_s):
                        checkpoint()
            checkpoint()
            token.undeclare()
            queryable.undeclare()
            sub.undeclare()
        return self.stats
