"""The trainer node on a real Zenoh session (loopback, in this process): what it does with
each transition it is given, good and bad, and what it sends back."""

from __future__ import annotations

import contextlib
import queue
import threading

import msgspec
import torch

from foundation.config import load_config
from gateway.keys import Keys
from gateway.messages import PolicyAction, PolicyWeights, Transition, decode, encode
from gateway.session import QOS, ZenohConfig, free_tcp_port, open_session
from tests.conftest import PAPER_CONFIG
from tests.services.helpers import drain, wait_for
from trainer.service import TrainerService
from trainer.supervised_ac import SupervisedAC, transition_tensors

KEYS = Keys()

GOOD = Transition(agent_id="battery", epoch="e1", interval_id=7,
                  observation=(72.0, 61.0, 300.0, 14.0, 1250.0), supervisor_action=(-0.5, 0.7),
                  actor_action=(0.3, -0.2), applied_action=(0.3, -0.2), k=0.5,
                  shield_fired=False, violations_before_shield=(), penalty_aud=0.0,
                  revenue_aud=120.0, reward=0.12,
                  next_observation=(80.0, 72.0, 450.0, 15.0, 1300.0), policy_version=0,
                  participant=load_config(PAPER_CONFIG).participant)


@contextlib.contextmanager
def running_trainer(paper_config, **kwargs):
    """A TrainerService (``kwargs``) on its own loopback session, up (its liveliness token
    seen), and a session beside it: yields the trainer, a publisher of transitions and a
    queue of ("action" | "policy", payload) as heard. One subscriber for both keys: each
    subscriber's callbacks run in a thread of their own, so two subscribers could hear
    the two in either order. The trainer is stopped, and must have stopped, on exit."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    stop = threading.Event()
    trainer = TrainerService(paper_config, zenoh=ZenohConfig(listen=(ep,)), stop=stop,
                             **kwargs)
    worker = threading.Thread(target=trainer.run, daemon=True)
    worker.start()
    got: queue.Queue = queue.Queue()
    up = threading.Event()
    try:
        with open_session(ZenohConfig(connect=(ep,))) as session:
            kinds = {KEYS.action("battery"): "action", KEYS.policy("battery"): "policy"}
            session.declare_subscriber(
                KEYS.action("battery").rsplit("/", 1)[0] + "/*",
                lambda s: str(s.key_expr) in kinds and got.put((kinds[str(s.key_expr)],
                                                                s.payload.to_bytes())))
            alive = session.liveliness().declare_subscriber(
                KEYS.alive("trainer", "battery"), lambda s: up.set(), history=True)
            wait_for(up.is_set, 30, "the trainer's liveliness token")
            pub = session.declare_publisher(KEYS.transition("battery"),
                                            **QOS["transition"].publisher_kwargs())
            yield trainer, session, pub, got
            alive.undeclare()
    finally:
        stop.set()
        worker.join(30)
    assert not worker.is_alive()


def test_bad_transitions_are_counted_and_a_good_one_is_learned_and_answered(paper_config) -> None:
    """Undecodable bytes and a transition of the wrong sizes are refused with their
    reasons and the trainer goes on; the good transition is learned, and the trainer
    sends the actor's mean for its next state (the numbers a learner that learned the
    same transition computes) and then weights of that version."""
    with running_trainer(paper_config) as (trainer, _, pub, got):
        pub.put(b"{not json")
        pub.put(encode(msgspec.structs.replace(GOOD, interval_id=6, observation=(1.0,))))
        pub.put(encode(GOOD))
        wait_for(lambda: trainer.stats.learned == 1, 30, "the good transition learned")
        messages = []
        wait_for(lambda: (messages.extend(drain(got)) or
                          any(k == "policy" and decode(p, PolicyWeights).version == 1
                              for k, p in messages)), 30, "weights of version 1")
    assert trainer.stats.rejected == {"decode": 1, "shape": 1}, trainer.stats.rejected
    actions = [decode(p, PolicyAction) for k, p in messages if k == "action"]
    assert len(actions) == 1
    a = actions[0]
    assert (a.agent_id, a.epoch, a.interval_id, a.version, a.observation) == \
        ("battery", "e1", 8, 1, GOOD.next_observation)
    ref = SupervisedAC(paper_config.supervised_ac, seed=paper_config.seed)
    ref.learn_tensors(*transition_tensors(GOOD))
    expected = ref.actor_mean(torch.tensor(GOOD.next_observation, dtype=torch.float64))
    assert a.actor_mean == tuple(expected.tolist())
    # The action went out before the weights of its version.
    order = [k for k, p in messages if k == "action" or
             (k == "policy" and decode(p, PolicyWeights).version == 1)]
    assert order == ["action", "policy"]


def test_weights_between_publications_are_encoded_for_a_query(paper_config) -> None:
    """With weights published every 10th version (as ``pricemaker run`` has the paper
    learner's), the version learned since the last is not on the wire, but a query for
    the policy (what a strict bidder that lost its action makes) gets exactly it."""
    with running_trainer(paper_config, publish_every=10) as (trainer, session, pub, got):
        pub.put(encode(GOOD))
        messages: list = []
        wait_for(lambda: (messages.extend(drain(got)) or
                          any(k == "action" for k, _ in messages)), 30, "the action")
        wait_for(lambda: trainer.stats.learned == 1, 30, "the transition learned")
        threading.Event().wait(0.3)
        messages.extend(drain(got))
        published = [decode(p, PolicyWeights).version for k, p in messages if k == "policy"]
        assert 1 not in published  # not due before version 10 (0 went out at start)
        replies = [r.ok for r in session.get(KEYS.policy("battery"), timeout=5.0)
                   if r.ok is not None]
    assert len(replies) == 1
    answer = decode(replies[0].payload.to_bytes(), PolicyWeights)
    ref = SupervisedAC(paper_config.supervised_ac, seed=paper_config.seed)
    ref.learn_tensors(*transition_tensors(GOOD))
    from trainer.weights import policy_blob

    assert answer.version == 1 and answer.safetensors == policy_blob(ref)


def test_an_action_query_is_answered_with_the_weights_of_now(paper_config) -> None:
    """A strict bidder's first act of an epoch follows no transition: it asks for the
    action on its state (ActionQuery on the action key). The answer is the actor's mean
    for exactly that observation from the policy as learned so far (a reference learner's
    numbers); a malformed or another agent's query is counted and not answered."""
    from gateway.messages import ActionQuery

    obs = (70.0, 65.0, 123.0, 3.0, 1400.0)
    ask = ActionQuery(agent_id="battery", epoch="e1", interval_id=8, observation=obs)
    ref = SupervisedAC(paper_config.supervised_ac, seed=paper_config.seed)

    def answers(session, payload: bytes) -> list[PolicyAction]:
        return [decode(r.ok.payload.to_bytes(), PolicyAction)
                for r in session.get(KEYS.action("battery"), payload=payload, timeout=5.0)
                if r.ok is not None]

    with running_trainer(paper_config, publish_every=10) as (trainer, session, pub, _):
        first = answers(session, encode(ask))
        pub.put(encode(GOOD))
        wait_for(lambda: trainer.stats.learned == 1, 30, "the transition learned")
        second = answers(session, encode(ask))
        assert answers(session, b"{not json") == []
        assert answers(session, encode(msgspec.structs.replace(ask, agent_id="other"))) == []
        assert answers(session, encode(msgspec.structs.replace(ask, observation=(1.0,)))) == []
    assert trainer.stats.rejected == {"action_query_decode": 1, "action_query_wrong_agent": 1,
                                      "action_query_shape": 1}, trainer.stats.rejected
    assert trainer.stats.actions_answered == 2
    assert len(first) == 1 and len(second) == 1
    o = torch.tensor(obs, dtype=torch.float64)
    want0 = tuple(ref.actor_mean(o).tolist())
    ref.learn_tensors(*transition_tensors(GOOD))
    want1 = tuple(ref.actor_mean(o).tolist())
    assert want0 != want1
    for got, version, want in ((first[0], 0, want0), (second[0], 1, want1)):
        assert (got.agent_id, got.epoch, got.interval_id, got.version, got.observation) == \
            ("battery", "e1", 8, version, obs)
        assert got.actor_mean == want


def test_a_stream_of_duplicates_does_not_hold_back_the_checkpoint(paper_config, tmp_path) -> None:
    """A transition learned but not yet in a checkpoint is acknowledged once one falls
    due, even while resent duplicates keep the trainer's inbox from ever being idle
    (two bidders resending under load did: 62 transitions never acknowledged)."""
    from gateway.messages import TransitionAck

    with running_trainer(paper_config, checkpoint=tmp_path / "t.ckpt",
                         checkpoint_every=10_000) as (trainer, session, pub, _):
        acks: queue.Queue = queue.Queue()
        session.declare_subscriber(KEYS.transition_ack("battery"),
                                   lambda s: acks.put(decode(s.payload.to_bytes(), TransitionAck)))
        pub.put(encode(GOOD))
        wait_for(lambda: trainer.stats.learned == 1, 30, "the transition learned")
        got: list = []
        deadline = threading.Event()
        for _ in range(250):  # a duplicate every 20 ms for 5 s: never 0.1 s idle
            pub.put(encode(GOOD))
            got.extend(drain(acks))
            if got:
                break
            deadline.wait(0.02)
        assert got and GOOD.interval_id in got[0].interval_ids, got
        assert trainer.stats.duplicates >= 1
