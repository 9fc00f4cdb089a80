"""One number cannot poison a learner: a transition no real bidder could send is refused
by its bounds (field named), an update that would make a weight non-finite is undone, and
a checkpoint is never written non-finite."""

from __future__ import annotations

import msgspec
import pytest
import torch

from gateway.messages import PolicyAction, Transition
from trainer.bounds import (
    BoundsError,
    LearnerBounds,
    NonFiniteUpdate,
    check_action,
    check_bounds,
)
from trainer.checkpoint import CheckpointError, save_checkpoint
from trainer.learners import learn
from trainer.residual import ResidualLearner
from trainer.supervised_ac import SupervisedAC, transition_tensors

GOOD = Transition(agent_id="battery", epoch="e1", interval_id=7,
                  observation=(72.0, 61.0, 300.0, 14.0, 1250.0), supervisor_action=(-0.5, 0.7),
                  actor_action=(0.3, -0.2), applied_action=(0.3, -0.2), k=0.5,
                  shield_fired=False, violations_before_shield=(), penalty_aud=0.0,
                  revenue_aud=120.0, reward=0.12,
                  next_observation=(80.0, 72.0, 450.0, 15.0, 1300.0), policy_version=0)


def test_the_bounds_are_the_battery_and_the_price_limits_in_force(paper_config) -> None:
    b = LearnerBounds.from_config(paper_config)
    # June 2018: the floor -1000, the 2017-18 cap 14,200 and every later one (a feed
    # runs on later dates): the widest is the last in the table.
    assert b.price_lo == -1000.0 and b.price_hi >= 14_500.0
    assert (b.soe_lo, b.soe_hi) == (-1.0, 1030.0) and b.steps_per_day == 48
    assert b.revenue_aud == b.price_hi * 300.0 * 1.0  # 30 minutes: the 1 h floor
    check_bounds(b, GOOD)


@pytest.mark.parametrize(("field", "value", "says"), [
    ("reward", 1e39, "reward = 1e+39"),
    ("reward", 3e38, "reward"),
    ("revenue_aud", -1e12, "revenue_aud"),
    ("penalty_aud", -1.0, "penalty_aud"),
    ("k", 1.5, "k = 1.5"),
    ("observation", (72.0, 61.0, 5000.0, 14.0, 1250.0), "observation[2] = 5000.0"),
    ("observation", (1e39, 61.0, 300.0, 14.0, 1250.0), "observation[0]"),
    ("observation", (72.0, 61.0, 300.0, 48.0, 1250.0), "observation[3]"),
    ("next_observation", (80.0, -2000.0, 450.0, 15.0, 1300.0), "next_observation[1]"),
    ("actor_action", (3e38, 0.0), "actor_action[0]"),
    ("supervisor_action", (-1.5, 0.7), "supervisor_action[0]"),
    ("applied_action", (0.3, 250.0), "applied_action[1]"),  # 25,000 $/MWh
])
def test_a_field_no_bidder_could_send_is_refused_by_name(paper_config, field, value,
                                                         says) -> None:
    b = LearnerBounds.from_config(paper_config)
    with pytest.raises(BoundsError) as refused:
        check_bounds(b, msgspec.structs.replace(GOOD, **{field: value}))
    assert str(refused.value).startswith(says), refused.value


def test_an_action_out_of_bounds_is_refused(paper_config) -> None:
    b = LearnerBounds.from_config(paper_config)
    a = PolicyAction(agent_id="battery", epoch="e1", interval_id=8, version=1,
                     observation=GOOD.next_observation, actor_mean=(0.4, 0.1))
    check_action(b, a)
    with pytest.raises(BoundsError, match="actor_mean"):
        check_action(b, msgspec.structs.replace(a, actor_mean=(3e38, 0.0)))


def _state(sac: SupervisedAC) -> list[torch.Tensor]:
    return [t.clone() for t in (sac._actor_flat, sac._critic_flat, sac.opt_supervised.sum,
                                sac.opt_policy.sum, sac.opt_critic.sum, sac.norm.count,
                                sac.norm.mean, sac.norm.m2)]


@pytest.mark.parametrize("poison", [
    {"reward": 1e39},  # infinite in float32: refused before anything moves
    {"observation": (1e39, 61.0, 300.0, 14.0, 1250.0)},
    {"reward": 3e38},  # finite in float32: the update overflows, and is undone
    {"actor_action": (3e38, 0.0)},
])
def test_an_update_that_would_go_non_finite_is_undone(paper_config, poison) -> None:
    """In one process too (no trainer's bounds in between): the learner refuses, its
    weights, optimiser and normaliser exactly as before, its version unchanged; it then
    learns the next good transition exactly as a learner that never saw the poison."""
    sac = SupervisedAC(paper_config.supervised_ac, seed=3)
    ref = SupervisedAC(paper_config.supervised_ac, seed=3)
    for learner in (sac, ref):
        learner.learn_tensors(*transition_tensors(GOOD))
    before = _state(sac)
    with pytest.raises(NonFiniteUpdate):
        learn(sac, msgspec.structs.replace(GOOD, interval_id=8, **poison))
    assert sac.version == 1
    assert all(torch.equal(a, b) for a, b in zip(before, _state(sac), strict=True))
    nxt = msgspec.structs.replace(GOOD, interval_id=9, reward=0.3)
    for learner in (sac, ref):
        learner.learn_tensors(*transition_tensors(nxt))
    assert all(torch.equal(a, b) for a, b in zip(_state(ref), _state(sac), strict=True))


def test_the_residual_learner_refuses_a_non_finite_advantage(paper_config) -> None:
    r = ResidualLearner(paper_config.residual, seed=0)
    obs = (0.1,) * 9
    r.learn(obs, (0.1, -0.1), 0.5)
    with pytest.raises(NonFiniteUpdate):
        r.learn(obs, (0.1, -0.1), 1e39)
    assert len(r.buffer) == 1 and r.version == 1  # never stored: it is never sampled


def test_a_non_finite_checkpoint_is_never_written(paper_config, tmp_path) -> None:
    sac = SupervisedAC(paper_config.supervised_ac, seed=3)
    path = tmp_path / "t.ckpt"
    save_checkpoint(path, sac, {("e1", 0)})
    kept = path.read_bytes()
    with torch.no_grad():
        sac.actor_net[0].weight[0, 0] = float("nan")
    with pytest.raises(CheckpointError, match="not finite"):
        save_checkpoint(path, sac, {("e1", 0), ("e1", 1)})
    assert path.read_bytes() == kept


def test_the_residual_learner_undoes_an_update_that_goes_non_finite(paper_config) -> None:
    """A finite advantage too large for the update (3e38: its squared error overflows)
    is stored, but the update it causes is undone: weights and optimiser state exactly
    as before."""
    cfg = msgspec.structs.replace(paper_config.residual, warmup=2, batch_size=2)
    r = ResidualLearner(cfg, seed=0)
    obs = (0.1,) * 9
    for a in (0.5, 0.4, 0.3):
        r.learn(obs, (0.1, -0.1), a)
    before = [p.detach().clone() for p in (*r.actor_net.parameters(), *r.critic_net.parameters())]
    adam = {k: v.clone() for st in r.opt_critic.state.values() for k, v in st.items()}
    stats = r.learn(obs, (0.1, -0.1), 3e38)
    after = [p.detach() for p in (*r.actor_net.parameters(), *r.critic_net.parameters())]
    assert r.refused["update"] >= 1 and stats.critic_loss is None
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))
    now = {k: v for st in r.opt_critic.state.values() for k, v in st.items()}
    assert all(torch.equal(adam[k], now[k]) for k in adam)
