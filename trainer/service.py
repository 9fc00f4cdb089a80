"""The trainer service: learns from the bidder's transitions, publishes its weights.

Inputs:  ``<p>/agent/<agent>/transition`` (Transition).
Outputs: ``<p>/agent/<agent>/policy`` (PolicyWeights; also a queryable answering the
         latest, for late joiners), ``action`` (PolicyAction: the actor's mean for the
         transition's next state, the paper learner's; also a queryable answering an
         ActionQuery, the action for the observation asked), ``transition_ack``
         (TransitionAck), ``metrics`` (TrainingMetrics), ``policy_published``
         (PolicyPublished: each version published, for watchers), liveliness
         ``<p>/alive/trainer/<m>/<agent>``.

Each new transition is learned once (deduplicated on (epoch, interval id), across
restarts too: the set is in the checkpoint) and the weights are published every
``publish_every`` updates (a strict bidder waits for them, or for the PolicyAction that
goes out before them, whichever comes first; ``pricemaker run`` publishes the paper
learner's every 10th, its bidder acting on the actions) and at the end. A query for the
weights is answered with the current ones, encoded on demand if they are newer than the
last published (a strict bidder that lost an action asks). A
transition that fails validation is counted and dropped. Checkpoints are written every
``checkpoint_every`` updates, at least every ``checkpoint_s`` seconds while learning, and
on exit; a restarted trainer resumes from the last one. A transition is acknowledged
only once a checkpoint holds it (at once when there is no checkpoint file): until then
the bidder keeps it in its outbox and resends it, so a trainer killed between two
checkpoints loses nothing, and counts nothing twice.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from safetensors import SafetensorError

from foundation.config import ScenarioConfig
from gateway.keys import Keys
from gateway.messages import (
    ACK_MOST,
    ActionQuery,
    MessageError,
    PolicyAction,
    PolicyPublished,
    TrainingMetrics,
    Transition,
    TransitionAck,
    decode,
    encode,
    too_large,
)
from gateway.session import QOS, ZenohConfig, direct, open_session
from trainer.bounds import (
    BoundsError,
    LearnerBounds,
    NonFiniteUpdate,
    check_bounds,
    check_observation,
)
from trainer.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from trainer.learners import (
    Learner,
    TransitionError,
    action_for,
    check_transition,
    learn,
    make_learner,
    next_action,
)
from trainer.networks import OBS_DIM
from trainer.supervised_ac import SupervisedAC
from trainer.weights import encode_weights

__all__ = ["QUERY_WAIT_S", "TrainerService", "TrainerStats"]

log = logging.getLogger(__name__)

QUERY_WAIT_S = 2.0
"""How long a query for the weights waits for the main loop to encode the current ones."""

_INBOX_SIZE = 100_000
"""Transitions (and queries) waiting for the main loop; more are shed, counted."""

_WANTED = object()
"""The inbox's mark of a query for weights newer than the last published (its key and an
event to set once they are)."""
_ASKED = object()
"""The inbox's mark of an ActionQuery (its agent, the query, a list for the answer's
payload and an event to set once it is there)."""


@dataclass
class TrainerStats:
    learned: int = 0
    duplicates: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    resumed_version: int | None = None
    update_s: list[float] = field(default_factory=list)
    """Per transition: the learning (publication excluded)."""
    publish_s: list[float] = field(default_factory=list)
    """Per publication (the next state's action, the weights): computing and encoding it,
    and handing it to Zenoh."""
    checkpoint_errors: int = 0
    actions_answered: int = 0
    """ActionQueries answered (a strict bidder's acts that no transition precedes)."""


class _Publishers(NamedTuple):
    """One agent's outputs."""

    weights: Any  # zenoh.Publisher, each
    ack: Any
    metrics: Any
    action: Any
    published: Any
    """The notice of each version published, for watchers (the view must not subscribe
    to the weights themselves: :class:`gateway.messages.PolicyPublished`)."""


@dataclass
class _Policy:
    """One learner and what belongs to it: the transitions it holds, those not yet in a
    checkpoint (not yet acknowledged), its checkpoint file and the agents it serves."""

    learner: Learner
    agents: tuple[str, ...]
    checkpoint: Path | None
    bounds: LearnerBounds
    """What a real bidder of the scenario can send this learner."""
    learned: set[tuple[str, int]] = field(default_factory=set)
    unacked: list[Transition] = field(default_factory=list)
    epoch: str = ""
    last_checkpoint: float = 0.0
    published: int = -1
    """The version last published."""


class TrainerService:
    """One trainer for one or several agents (``agents``; default the scenario's): with
    ``shared`` one policy learns from all of them and is published to each, otherwise each
    agent has its own (checkpoints then get the agent id in their name). ``controller``
    names the learned controller whose learner it runs."""

    def __init__(self, config: ScenarioConfig, *, zenoh: ZenohConfig | None = None,
                 stop: threading.Event | None = None, publish_every: int = 1,
                 checkpoint: Path | None = None, checkpoint_every: int = 500,
                 checkpoint_s: float = 1.0, agents: tuple[str, ...] | None = None,
                 shared: bool = False, controller: str = "supervised_ac"):
        self.config = config
        self.controller = controller
        svc = config.services
        self.zenoh = zenoh or svc.zenoh
        self.keys = Keys(svc.prefix, svc.market_id)
        self.agents = tuple(agents or (svc.agent_id,))
        self.shared = shared
        self.stop = stop or threading.Event()
        self.publish_every = max(1, publish_every)
        self.checkpoint = checkpoint
        self.checkpoint_every = checkpoint_every
        self.checkpoint_s = checkpoint_s
        self.stats = TrainerStats()
        # A deque and an event, as the bidder's and the market's inboxes: queue.Queue's
        # lock and condition on each side of the hand-over cost the loop's wake-up.
        self._inbox: deque[tuple[object, object]] = deque()
        self._wake = threading.Event()
        self._latest: dict[str, bytes] = {}
        self._by_key: dict[str, _Policy] = {}
        """Each policy key's policy (set by :meth:`run`, for the queryable)."""
        self._by_action_key: dict[str, str] = {}
        """Each action key's agent (set by :meth:`run`, for the action queryable)."""
        self._lock = threading.Lock()
        self._shed: Counter[str] = Counter()

    def _offer(self, agent: str, sample) -> None:
        """Zenoh's callback: never blocks; an oversized transition or a full inbox is shed
        and counted (the bidder resends what is not acknowledged)."""
        if too_large(len(sample.payload), Transition):
            self._shed["oversize"] += 1
            return
        if not self._put((agent, sample.payload.to_bytes())):
            self._shed["inbox_full"] += 1

    def _put(self, item: tuple[object, object]) -> bool:
        """Hand ``item`` to the main loop (False: its inbox is full)."""
        if len(self._inbox) >= _INBOX_SIZE:
            return False
        self._inbox.append(item)
        if not self._wake.is_set():
            self._wake.set()
        return True

    def _next(self, timeout: float) -> tuple[object, object] | None:
        """The oldest item of the inbox, waiting up to ``timeout`` for one (None: none)."""
        if not self._inbox:
            self._wake.clear()
            if not self._inbox:  # (one may have come between the check and the clear)
                self._wake.wait(timeout)
        try:
            return self._inbox.popleft()
        except IndexError:
            return None

    def _on_query(self, query) -> None:
        """The latest weights, as of now: weights learned since the last publication
        (``publish_every`` > 1) are encoded by the main loop first (asked through the
        inbox; this runs in a thread of Zenoh's Python callbacks, which may wait)."""
        key = str(query.key_expr)
        pol = self._by_key.get(key)
        # (two ints read from another thread: at worst a version learned this instant is
        # missed, and the asker asks again)
        if pol is not None and pol.published != pol.learner.version:
            done = threading.Event()
            if self._put((_WANTED, (key, done))):  # (else a flooded inbox: the last published)
                done.wait(QUERY_WAIT_S)
        with self._lock:
            payload = self._latest.get(key)
        if payload is not None:
            query.reply(key, payload)

    def _on_action_query(self, query) -> None:
        """A strict bidder's ActionQuery: the main loop computes the actor's mean with the
        weights of now (this runs in a thread of Zenoh's Python callbacks, which may
        wait); a malformed query is counted and not answered."""
        key = str(query.key_expr)
        agent = self._by_action_key.get(key)
        payload = query.payload
        if agent is None or payload is None:
            return
        try:
            q = decode(payload.to_bytes(), ActionQuery)
        except MessageError as exc:
            self._shed["action_query_decode"] += 1
            log.warning("action query rejected: %s", exc)
            return
        if q.agent_id != agent:
            self._shed["action_query_wrong_agent"] += 1
            return
        answer: list[bytes] = []
        done = threading.Event()
        if not self._put((_ASKED, (agent, q, answer, done))):
            return  # (a flooded inbox: the bidder acts on its weights)
        done.wait(QUERY_WAIT_S)
        if answer:
            query.reply(key, answer[0])

    def _policies(self) -> dict[str, _Policy]:
        cfg = self.config
        groups = [self.agents] if self.shared else [(a,) for a in self.agents]
        by_agent: dict[str, _Policy] = {}
        for group in groups:
            path = self.checkpoint
            if path is not None and len(groups) > 1:
                path = path.with_name(f"{path.stem}-{group[0]}{path.suffix}")
            learner = make_learner(self.controller, cfg)
            pol = _Policy(learner, group, path, LearnerBounds.from_config(
                cfg, residual=not isinstance(learner, SupervisedAC)))
            if path is not None and path.exists():
                try:
                    pol.learned = load_checkpoint(path, pol.learner)
                    self.stats.resumed_version = pol.learner.version
                    log.info("resumed from %s at version %d", path, pol.learner.version)
                except CheckpointError as exc:
                    log.error("%s: starting afresh", exc)
            for a in group:
                by_agent[a] = pol
        return by_agent

    def run(self) -> TrainerStats:
        """Learn until stopped: each inbox item is a transition to learn
        (:meth:`_learn`), or a bidder's query to answer (:meth:`_answer_action`,
        :meth:`_answer_weights`); between items, the checkpoints that are due."""
        k = self.keys
        self._by_agent = policies = self._policies()
        self._by_key = {k.policy(a): pol for a, pol in policies.items()}
        self._by_action_key = {k.action(a): a for a in policies}
        unique = list({id(p): p for p in policies.values()}.values())
        with open_session(self.zenoh) as session:
            declared = self._declare(session)
            for pol in unique:
                pol.last_checkpoint = time.monotonic()
                self._publish(pol)  # version 0 (or the resumed one): a bidder can act at once
            declared += [session.liveliness().declare_token(k.alive("trainer", a))
                         for a in self.agents]
            self._started = time.perf_counter()
            while not self.stop.is_set():
                # A checkpoint falls due by time whether or not the inbox is idle: under a
                # stream of resent duplicates (two bidders resending what a checkpoint has
                # not acknowledged yet) it never was, and nothing more was ever acknowledged.
                for pol in unique:
                    if pol.unacked and \
                            time.monotonic() - pol.last_checkpoint >= self.checkpoint_s:
                        self._checkpoint(pol)
                item = self._next(0.1)
                if item is None:
                    continue
                agent, payload = item
                if agent is _ASKED:  # a bidder's question: the action for its state
                    self._answer_action(*payload)  # type: ignore[misc]
                elif agent is _WANTED:  # a query for weights learned since the last publication
                    self._answer_weights(*payload)  # type: ignore[misc]
                else:
                    self._learn(agent, payload)  # type: ignore[arg-type]
            for pol in unique:
                if pol.published != pol.learner.version:
                    self._publish(pol)  # the final weights, for the view and a late reader
                self._checkpoint(pol)
            # (the tokens first, then the queryables, then the subscriptions)
            for d in reversed(declared):
                d.undeclare()
        self.stats.rejected.update(self._shed)
        return self.stats

    # ------------------------------------------------------------ ports
    def _declare(self, session) -> list:
        """Each agent's publishers (:class:`_Publishers`), transition subscription and
        queryables (returned to undeclare, subscriptions first in the list)."""
        k = self.keys

        def publisher(key: str, qos: str):
            return session.declare_publisher(key, **QOS[qos].publisher_kwargs())

        self._pubs = {a: _Publishers(weights=publisher(k.policy(a), "weights"),
                                     ack=publisher(k.transition_ack(a), "market"),
                                     metrics=publisher(k.metrics(a), "metrics"),
                                     action=publisher(k.action(a), "action"),
                                     published=publisher(k.policy_published(a), "view"))
                      for a in self.agents}
        subs = [session.declare_subscriber(k.transition(a),
                                           direct(lambda s, a=a: self._offer(a, s)))
                for a in self.agents]
        queryables = [session.declare_queryable(k.policy(a), self._on_query)
                      for a in self.agents]
        queryables += [session.declare_queryable(k.action(a), self._on_action_query)
                       for a in self.agents]
        return [*subs, *queryables]

    def _publish(self, pol: _Policy) -> None:
        """The policy's weights to each of its agents (kept for the queryable), and the
        notice of the version for watchers."""
        k = self.keys
        pol.published = pol.learner.version
        for a in pol.agents:
            payload = encode(encode_weights(pol.learner, a, pol.epoch, len(pol.agents)))
            with self._lock:
                self._latest[k.policy(a)] = payload
            self._pubs[a].weights.put(payload)
            self._pubs[a].published.put(encode(PolicyPublished(
                agent_id=a, version=pol.learner.version, epoch=pol.epoch)))

    def _publish_due(self, pol: _Policy) -> None:
        if pol.learner.version % self.publish_every == 0:
            t = time.perf_counter()
            self._publish(pol)
            self.stats.publish_s.append(time.perf_counter() - t)

    def _ack(self, pol: _Policy, msgs: list[Transition]) -> None:
        # One message per agent and epoch (and ACK_MOST intervals), not one per
        # transition: a checkpoint acknowledges a second's worth at once.
        groups: dict[tuple[str, str], list[int]] = {}
        for m in msgs:
            groups.setdefault((m.agent_id, m.epoch), []).append(m.interval_id)
        for (agent_id, epoch), ids in groups.items():
            for i in range(0, len(ids), ACK_MOST):
                self._pubs[agent_id].ack.put(encode(TransitionAck(
                    agent_id=agent_id, epoch=epoch, interval_ids=tuple(ids[i:i + ACK_MOST]),
                    policy_version=pol.learner.version)))

    def _checkpoint(self, pol: _Policy) -> None:
        """Save the policy (when it has a file), then acknowledge what it now holds."""
        if pol.checkpoint is not None:
            try:
                save_checkpoint(pol.checkpoint, pol.learner, pol.learned)
            except (OSError, SafetensorError, CheckpointError) as exc:
                # A full disk: keep learning; acknowledge nothing not yet durable (the
                # bidder keeps resending it), and try again later.
                self.stats.checkpoint_errors += 1
                log.error("checkpoint %s failed (%s): transitions stay unacknowledged",
                          pol.checkpoint, exc)
                pol.last_checkpoint = time.monotonic()
                return
        self._ack(pol, pol.unacked)
        pol.unacked.clear()
        pol.last_checkpoint = time.monotonic()

    # ------------------------------------------------------------ inbox items
    def _answer_action(self, asker: str, q: ActionQuery, answer: list[bytes],
                       done: threading.Event) -> None:
        """An ActionQuery: the actor's mean for the observation asked, with the weights of
        now (a malformed observation is counted and not answered)."""
        pol = self._by_agent[asker]
        try:
            if len(q.observation) == OBS_DIM:
                check_observation(pol.bounds, q.observation)
            mean = action_for(pol.learner, q.observation)
        except BoundsError as exc:
            self.stats.rejected["action_query_out_of_bounds"] += 1
            log.warning("action query rejected: %s", exc)
            mean = None
        except TransitionError as exc:
            self.stats.rejected["action_query_shape"] += 1
            log.warning("action query rejected: %s", exc)
            mean = None
        if mean is not None:
            answer.append(encode(PolicyAction(
                agent_id=asker, epoch=q.epoch, interval_id=q.interval_id,
                version=pol.learner.version, observation=q.observation, actor_mean=mean)))
            self.stats.actions_answered += 1
        done.set()

    def _answer_weights(self, key: str, done: threading.Event) -> None:
        pol = self._by_key[key]
        if pol.published != pol.learner.version:
            self._publish(pol)
        done.set()

    def _learn(self, agent: str, payload: bytes) -> None:
        """One transition: decoded and checked (a bad one counted and dropped), learned
        once (a duplicate re-acknowledged when the ack was lost), its metrics out, a
        checkpoint when one is due."""
        try:
            msg = decode(payload, Transition)
        except MessageError as exc:
            self.stats.rejected["decode"] += 1
            log.warning("transition rejected: %s", exc)
            return
        if msg.agent_id != agent:
            self.stats.rejected["wrong_agent"] += 1
            return
        if msg.participant != self.config.participant:
            # (not learned, and it cannot take the place of the real bidder's transition
            # for its interval)
            self.stats.rejected["participant_mismatch"] += 1
            log.warning("transition for interval %d rejected: participant %r, this "
                        "trainer's scenario is %s", msg.interval_id, msg.participant[:80],
                        self.config.participant)
            return
        pol = self._by_agent[agent]
        try:
            check_transition(pol.learner, msg)
        except TransitionError as exc:
            self.stats.rejected["shape"] += 1
            log.warning("transition rejected: %s", exc)
            return
        try:
            check_bounds(pol.bounds, msg)
        except BoundsError as exc:
            self.stats.rejected["out_of_bounds"] += 1
            log.warning("transition for interval %d rejected: %s", msg.interval_id, exc)
            return
        # One policy can learn from several agents: their transitions are told apart by
        # agent as well as by epoch and interval.
        key = (msg.epoch if len(pol.agents) == 1 else f"{agent}/{msg.epoch}", msg.interval_id)
        if key in pol.learned:
            self.stats.duplicates += 1
            if all((m.agent_id, m.epoch, m.interval_id) != (agent, msg.epoch, msg.interval_id)
                   for m in pol.unacked):
                self._ack(pol, [msg])  # already durable: the ack was lost
            return

        deferred: list[_Policy] = []

        def ready() -> None:
            # The policy is final. A strict bidder waits on it: the action for its next
            # state goes out at once (a few numbers); the weights, which it needs only
            # without that action, once the update is done (the residual learner has no
            # action: its weights at once).
            pol.epoch = msg.epoch
            t = time.perf_counter()
            mean = next_action(pol.learner, msg)
            if mean is None:
                self._publish_due(pol)
                return
            self._pubs[msg.agent_id].action.put(encode(PolicyAction(
                agent_id=msg.agent_id, epoch=msg.epoch, interval_id=msg.interval_id + 1,
                version=pol.learner.version, observation=msg.next_observation,
                actor_mean=mean)))
            self.stats.publish_s.append(time.perf_counter() - t)
            deferred.append(pol)

        published = len(self.stats.publish_s)
        t0 = time.perf_counter()
        try:
            u = learn(pol.learner, msg, policy_ready=ready)
        except NonFiniteUpdate as exc:
            # Undone, the last good weights kept; held as dealt with (and acknowledged)
            # so that the bidder does not resend it for ever.
            self.stats.rejected["non_finite_update"] += 1
            log.warning("transition for interval %d not learned: %s", msg.interval_id, exc)
            pol.learned.add(key)
            pol.unacked.append(msg)
            return
        self.stats.update_s.append(time.perf_counter() - t0 - sum(
            self.stats.publish_s[published:]))  # (the learning alone)
        for later in deferred:
            self._publish_due(later)
        pol.learned.add(key)
        self.stats.learned += 1
        elapsed = time.perf_counter() - self._started
        self._pubs[agent].metrics.put(encode(TrainingMetrics(
            agent_id=agent, version=pol.learner.version, k=msg.k, reward=msg.reward,
            interval_id=msg.interval_id,
            updates_per_s=self.stats.learned / elapsed if elapsed > 0 else 0.0, **u)))
        pol.unacked.append(msg)
        if (pol.checkpoint is None or pol.learner.version % self.checkpoint_every == 0
                or time.monotonic() - pol.last_checkpoint >= self.checkpoint_s):
            self._checkpoint(pol)
