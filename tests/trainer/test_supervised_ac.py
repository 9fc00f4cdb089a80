"""Each of Algorithm 1's updates moves the parameters by the step its formula asks for.

The expected gradients are computed here, independently, from the formulas (plain
autograd on copies of the networks); Adagrad's first step from a zero accumulator is
-lr g / (|g| + 1e-10). The authors' code had an inert policy-gradient step: this one is
live, and its direction follows the sign of delta."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from msgspec.structs import replace
from tensordict import TensorDict

from foundation.config import SupervisedACConfig
from trainer.supervised_ac import SupervisedAC

CFG = SupervisedACConfig(supervised_lr=0.01, policy_gradient_lr=0.02, critic_lr=0.03,
                         exploration_sigma=0.5)
S = torch.tensor([[72.0, 61.0, 300.0, 14.0, 1250.0]])
S_NEXT = torch.tensor([[80.0, 72.0, 450.0, 15.0, 1300.0]])


def transition(reward: float) -> TensorDict:
    return TensorDict({
        "observation": S, "supervisor_action": torch.tensor([[-0.5, 0.72]]),
        "actor_action": torch.tensor([[0.3, -0.2]]),
        "next": {"observation": S_NEXT, "reward": torch.tensor([[reward]]),
                 "done": torch.tensor([[False]]), "terminated": torch.tensor([[False]])},
    }, batch_size=[1])


def adagrad_first_step(lr: float, grads: list[torch.Tensor]) -> list[torch.Tensor]:
    return [-lr * g / (g.abs() + 1e-10) for g in grads]


def params(net) -> list[torch.Tensor]:
    return [p.detach().clone() for p in net.parameters()]


def prepared(reward: float = 1.0) -> tuple[SupervisedAC, TensorDict]:
    ac = SupervisedAC(CFG, seed=3)
    # A few states so the running normaliser has a real mean and spread.
    for row in (S, S_NEXT, S * 1.1):
        ac.norm.update(row)
    return ac, transition(reward)


def test_supervised_step() -> None:
    ac, td = prepared()
    net = copy.deepcopy(ac.actor_net)
    loss = 0.5 * (net(ac.norm(td["observation"])) - td["supervisor_action"]).pow(2).sum()
    expected = adagrad_first_step(CFG.supervised_lr, torch.autograd.grad(loss, list(net.parameters())))
    before = params(ac.actor_net)
    ac.supervised_step(td)
    for b, a, e in zip(before, params(ac.actor_net), expected, strict=True):
        torch.testing.assert_close(a - b, e, rtol=1e-5, atol=1e-7)
    assert any((a != b).any() for a, b in zip(before, params(ac.actor_net), strict=True))


def test_td_error_is_the_bellman_residual() -> None:
    ac, td = prepared(reward=2.5)
    delta, target = ac.td_error(td)
    v = lambda s: ac.critic_net(ac.norm(s)).item()  # noqa: E731
    assert delta.item() == pytest.approx(2.5 + CFG.gamma * v(S_NEXT) - v(S), rel=1e-5)
    assert target.item() == pytest.approx(2.5 + CFG.gamma * v(S_NEXT), rel=1e-5)


@pytest.mark.parametrize("reward", [5.0, -5.0])
def test_policy_gradient_step_is_live_and_follows_delta(reward) -> None:
    ac, td = prepared(reward)
    delta, _ = ac.td_error(td)
    net = copy.deepcopy(ac.actor_net)
    loc = net(ac.norm(td["observation"]))
    sigma = CFG.exploration_sigma
    x = td["actor_action"]
    log_prob = (-((x - loc) ** 2) / (2 * sigma**2) - math.log(sigma)
                - 0.5 * math.log(2 * math.pi)).sum()
    # ascent on delta * ln pi: the step is +beta_2 delta grad ln pi, i.e. descent on -delta ln pi
    grads = torch.autograd.grad(-(delta.item() * log_prob), list(net.parameters()))
    expected = adagrad_first_step(CFG.policy_gradient_lr, grads)
    before = params(ac.actor_net)
    ac.policy_gradient_step(td, delta)
    moved = [a - b for a, b in zip(params(ac.actor_net), before, strict=True)]
    for m, e in zip(moved, expected, strict=True):
        torch.testing.assert_close(m, e, rtol=1e-5, atol=1e-7)
    assert sum(float(m.abs().sum()) for m in moved) > 0.0
    # After the step the actor's mean moved towards x when delta > 0, away when < 0.
    after = ac.actor_net(ac.norm(td["observation"])).detach()
    closer = (after - x).pow(2).sum() < (loc.detach() - x).pow(2).sum()
    assert bool(closer) == (delta.item() > 0)


def test_critic_step_descends_half_delta_squared() -> None:
    ac, td = prepared(reward=3.0)
    _, target = ac.td_error(td)
    net = copy.deepcopy(ac.critic_net)
    loss = 0.5 * (net(ac.norm(td["observation"])) - target).pow(2).sum()
    expected = adagrad_first_step(CFG.critic_lr, torch.autograd.grad(loss, list(net.parameters())))
    before = params(ac.critic_net)
    ac.critic_step(td, target)
    for b, a, e in zip(before, params(ac.critic_net), expected, strict=True):
        torch.testing.assert_close(a - b, e, rtol=1e-5, atol=1e-7)


def test_learn_runs_all_four_and_counts_versions() -> None:
    ac, td = prepared()
    actor0, critic0 = params(ac.actor_net), params(ac.critic_net)
    stats = ac.learn(td)
    assert ac.version == 1 and ac.norm.count.item() == 4
    assert all(math.isfinite(v) for v in (stats.supervised_loss, stats.critic_loss,
                                          stats.delta, stats.value, stats.log_prob))
    assert any((a != b).any() for a, b in zip(actor0, params(ac.actor_net), strict=True))
    assert any((a != b).any() for a, b in zip(critic0, params(ac.critic_net), strict=True))


def test_same_seed_same_networks() -> None:
    a, b = SupervisedAC(CFG, seed=7), SupervisedAC(CFG, seed=7)
    for x, y in zip(params(a.actor_net) + params(a.critic_net),
                    params(b.actor_net) + params(b.critic_net), strict=True):
        assert torch.equal(x, y)


def random_transitions(n: int, seed: int = 5):
    gen = torch.Generator().manual_seed(seed)
    scale = torch.tensor([30.0, 30.0, 100.0, 5.0, 300.0])
    for i in range(n):
        end = torch.tensor([[i % 50 == 49]])
        yield TensorDict({
            "observation": S + torch.randn(1, 5, generator=gen) * scale,
            "supervisor_action": torch.randn(1, 2, generator=gen),
            "actor_action": torch.randn(1, 2, generator=gen),
            "next": {"observation": S_NEXT + torch.randn(1, 5, generator=gen) * scale,
                     "reward": torch.randn(1, 1, generator=gen) * 3, "done": end,
                     "terminated": end}}, batch_size=[1])


@pytest.mark.parametrize("activation", ["leaky_relu", "relu", "tanh"])
def test_updates_equal_the_torchrl_modules_and_torch_optim_bit_for_bit(activation) -> None:
    """The learner's updates run on plain tensors (trainer.optim, functional layers, the
    backward pass written out, the normaliser in numpy); the reference is what they
    replaced: the TensorDict modules (ProbabilisticActor, torchrl's TD0Estimator) with
    autograd, torch.optim.Adagrad and the normaliser in torch, step by step (terminal
    steps too), for each activation the written-out backward knows."""
    from tests.reference.supervised_ac import ModuleLearner

    ac = SupervisedAC(replace(CFG, activation=activation), seed=11)
    ref = ModuleLearner(ac)
    for td in random_transitions(200):
        got = ac.learn(td)
        assert (got.supervised_loss, got.critic_loss, got.delta, got.value,
                got.log_prob) == ref.learn(td)
    ours = [*ac.actor_net.parameters(), *ac.critic_net.parameters(), *ac.norm.buffers()]
    assert all(torch.equal(a, b) for a, b in zip(ours, ref.tensors(), strict=True))


def test_the_numpy_normaliser_equals_its_torch_expressions_bit_for_bit() -> None:
    """From no sample (raw values through), one (no spread yet) and on, for one row and
    two, values far out (clipped) included."""
    from tests.reference.supervised_ac import TorchRunningNorm
    from trainer.networks import RunningNorm

    gen = torch.Generator().manual_seed(2)
    ours = RunningNorm(5, clip=3.0)
    ref = TorchRunningNorm(ours)
    scale = torch.tensor([30.0, 30.0, 100.0, 5.0, 300.0])
    for i in range(300):
        rows = S + torch.randn(2, 5, generator=gen) * scale * (1 + 20 * (i % 7 == 0))
        for x in (rows[:1], rows):
            a, b = ours(x), ref(x)
            assert a.dtype == b.dtype == torch.float32 and torch.equal(a, b)
        ours.update(rows[:1])
        ref.update(rows[:1])
        assert all(torch.equal(a, b) for a, b in zip(ours.buffers(), ref.buffers(), strict=True))
    assert ours.count.item() == 300


def test_the_next_states_action_is_the_bidders_own_computation() -> None:
    """What the trainer sends a strict bidder (``next_actor_mean``, inside
    ``policy_ready``) equals what the bidder computes from the published weights for that
    state (``actor_mean`` of a copy of the policy), bit for bit, update after update."""
    from trainer.supervised_ac import transition_tensors
    from trainer.weights import PolicyHolder, encode_weights
    from gateway.messages import Transition

    ac = SupervisedAC(CFG, seed=4)
    holder = PolicyHolder(CFG, "battery")
    gen = torch.Generator().manual_seed(9)
    scale = torch.tensor([30.0, 30.0, 100.0, 5.0, 300.0], dtype=torch.float64)
    for i in range(120):
        obs, nxt = (S.double() + torch.randn(2, 5, generator=gen, dtype=torch.float64) * scale)
        msg = Transition(agent_id="battery", epoch="e", interval_id=i,
                         observation=tuple(obs.tolist()),
                         supervisor_action=tuple(torch.randn(2, generator=gen).tolist()),
                         actor_action=tuple(torch.randn(2, generator=gen).tolist()),
                         applied_action=(0.0, 0.0), k=0.5, shield_fired=False,
                         violations_before_shield=(), penalty_aud=0.0, revenue_aud=1.0,
                         reward=float(torch.randn(1, generator=gen)), next_observation=
                         tuple(nxt.tolist()), policy_version=i)
        sent = []
        ac.learn_tensors(*transition_tensors(msg),
                         policy_ready=lambda: sent.append(ac.next_actor_mean()))
        holder.load(encode_weights(ac, "battery", "e"))
        assert torch.equal(sent[0], holder.actor_mean(torch.as_tensor(nxt.numpy())))
        assert torch.equal(sent[0], ac.actor_mean(nxt))
    with pytest.raises(RuntimeError, match="inside learn_tensors"):
        ac.next_actor_mean()


def test_a_transition_of_other_sizes_is_refused_with_them() -> None:
    from trainer.supervised_ac import transition_tensors
    from gateway.messages import Transition

    msg = Transition(agent_id="battery", epoch="e", interval_id=1, observation=(1.0, 2.0, 3.0),
                     supervisor_action=(0.0, 0.0), actor_action=(0.0, 0.0),
                     applied_action=(0.0, 0.0), k=0.5, shield_fired=False,
                     violations_before_shield=(), penalty_aud=0.0, revenue_aud=1.0, reward=0.1,
                     next_observation=(1.0, 2.0, 3.0, 4.0, 5.0), policy_version=1)
    with pytest.raises(ValueError, match=r"of \(3, 2, 2, 5\) values, not \(5, 2, 2, 5\)"):
        transition_tensors(msg)
