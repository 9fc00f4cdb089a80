"""The paper's Supervised Actor-Critic (``supervised_ac``), read top to bottom.

Not torchrl's ``SACLoss`` (that is the *Soft* Actor-Critic, another algorithm).

Networks (plain torch, :mod:`trainer.networks`; the bidder holds the same):

- ``observation`` (5 raw features, below) -> :class:`RunningNorm` -> the normalised state;
- actor: normalised state -> MLP (``actor_hidden``, LeakyReLU) -> ``loc`` (normalised
  [power, price]) with a fixed scale sigma: a Gaussian policy pi(a|s) = N(loc(s), sigma^2);
- critic: normalised state -> MLP (``critic_hidden``) -> V(s).

Observation (the paper's state): [price forecast of the interval $/MWh, last clearing
price $/MWh, state of energy MWh, step of day, demand forecast MW]. Actions are
normalised: power / ``power_scale_mw`` (+ generate, - charge), price /
``price_scale_aud_per_mwh``.

The updates of one transition t (Algorithm 1 of the paper), in :meth:`SupervisedAC.learn`:

1. supervised:      theta <- theta - beta_1 grad 1/2 |loc(s_t) - a_S,t|^2
2. TD error:        delta = r_t + gamma V(s_t+1) - V(s_t)        (torchrl's TD(0))
3. policy gradient: theta <- theta + beta_2 delta grad ln pi(x_t | s_t), x_t = a_A + a_E
4. critic:          omega <- omega - alpha grad 1/2 delta^2       (semi-gradient)

each with its own Adagrad optimiser, on fresh gradients every step. They run on plain
tensors (the layers called as functions, the backward pass written out in autograd's
own kernels, :class:`trainer.optim.FlatAdagrad`, torchrl's TD0Estimator's expression
written out). torchrl and autograd are the reference they are tested against, bit for
bit: the same networks as a ``ProbabilisticActor`` and a ``ValueOperator`` in
TensorDict modules, ``TD0Estimator``, ``backward()`` and ``torch.optim.Adagrad``
(``tests/reference/supervised_ac.py``), which took six times as long and made a
trainer import torchrl and tensordict (a third of its memory). Algorithm 1
takes step 1 just before acting at t; here it is taken with the others once t's outcome
is known, so that the bidder never learns (it only acts on published weights) and the
distributed run can equal the in-process one. The running normaliser takes s_t in at
the same time: the policy acting at t has seen s_0..s_t-1.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from foundation.config import SupervisedACConfig
from trainer.bounds import NonFiniteUpdate
from trainer.networks import (
    ACT_DIM,
    OBS_DIM,
    RunningNorm,
    actor_mean,
    actor_network,
    mlp,
)
from trainer.optim import FlatAdagrad, flat_layout, flatten_parameters

if TYPE_CHECKING:  # (a mapping of these keys is all the learner reads)
    from tensordict import TensorDict

log = logging.getLogger(__name__)

__all__ = ["OBS_DIM", "ACT_DIM", "RunningNorm", "SupervisedAC", "UpdateStats", "actor_mean",
           "actor_network", "transition_tensors"]


@dataclass(frozen=True)
class UpdateStats:
    """What one :meth:`SupervisedAC.learn` did (the training metrics)."""

    supervised_loss: float
    critic_loss: float | None
    """None: the critic's step was refused (it would have made a weight non-finite)."""
    delta: float
    value: float | None
    log_prob: float


def transition_tensors(msg) -> tuple[torch.Tensor, ...]:
    """A :class:`gateway.messages.Transition` as :meth:`SupervisedAC.learn_tensors` takes
    it: observation, supervisor action, actor action, next observation, reward, terminal
    (rows of one float32 array: one conversion, not five)."""
    parts = (msg.observation, msg.supervisor_action, msg.actor_action, msg.next_observation)
    if tuple(map(len, parts)) != (OBS_DIM, ACT_DIM, ACT_DIM, OBS_DIM):
        raise ValueError(f"observation, supervisor action, actor action, next observation "
                         f"of {tuple(map(len, parts))} values, not "
                         f"{(OBS_DIM, ACT_DIM, ACT_DIM, OBS_DIM)}")
    with np.errstate(over="ignore"):  # (beyond float32: infinite, refused by the learner)
        flat = torch.from_numpy(np.array([*msg.observation, *msg.supervisor_action,
                                          *msg.actor_action, *msg.next_observation,
                                          msg.reward], dtype=np.float32))
    return (flat[0:5].view(1, 5), flat[5:7].view(1, 2), flat[7:9].view(1, 2),
            flat[9:14].view(1, 5), flat[14:15].view(1, 1), torch.tensor([[msg.terminal]]))


class SupervisedAC:
    """Networks, optimisers and the updates. Deterministic given ``seed``."""

    def __init__(self, config: SupervisedACConfig, seed: int = 0):
        self.config = config
        torch.manual_seed(seed)  # the one seeding point of the networks' initial weights
        self.norm = RunningNorm(OBS_DIM, clip=config.normaliser_clip)
        self.actor_net = actor_network(config)
        self.critic_net = mlp(OBS_DIM, config.critic_hidden, 1, config.activation)
        self._gamma = torch.tensor(config.gamma)  # (as torchrl's TD0Estimator holds it)
        self._sigma = max(config.exploration_sigma, 1e-6)  # a zero sigma: still a density
        # Adagrad, each step in three tensor operations (trainer.optim: torch's arithmetic).
        self._actor_flat = actor_flat = flatten_parameters(self.actor_net)
        self._critic_flat = critic_flat = flatten_parameters(self.critic_net)
        self._actor, self._critic_mlp = _MLP(self.actor_net), _MLP(self.critic_net)
        self.opt_supervised = FlatAdagrad(self.actor_net, actor_flat, lr=config.supervised_lr)
        self.opt_policy = FlatAdagrad(self.actor_net, actor_flat, lr=config.policy_gradient_lr)
        self.opt_critic = FlatAdagrad(self.critic_net, critic_flat, lr=config.critic_lr)
        self.version = 0
        """Number of transitions learned from: the policy version."""
        self.refused: Counter[str] = Counter()
        """Updates refused because they would have made a weight non-finite, by part
        (``actor``: the whole update undone; ``critic``: its step undone, the actor's
        kept)."""
        self._next_z: torch.Tensor | None = None
        """Inside ``policy_ready``: the transition's next state, normalised."""

    # ------------------------------------------------------------------ acting
    def actor_mean(self, observation: torch.Tensor | np.ndarray) -> torch.Tensor:
        """a_A: the actor's mean action (normalised) for one raw observation."""
        return actor_mean(self.norm, self.actor_net, torch.as_tensor(observation))

    @torch.no_grad()
    def value(self, observation: torch.Tensor) -> float:
        """V(s): the critic's value of one raw observation."""
        z = self.norm(observation.reshape(1, OBS_DIM).float())
        return float(self._critic_mlp.forward(z)[0, 0])

    # ------------------------------------------------------------------ learning
    def learn(self, transition: TensorDict) -> UpdateStats:
        """Steps 1-4 above on one transition (batch size 1). Keys: ``observation``,
        ``supervisor_action``, ``actor_action`` (x_t), ``("next", "observation")``,
        ``("next", "reward")``, ``("next", "terminated")``."""
        return self.learn_tensors(
            transition["observation"], transition["supervisor_action"],
            transition["actor_action"], transition["next", "observation"],
            transition["next", "reward"], transition["next", "terminated"])

    def learn_tensors(self, observation: torch.Tensor, supervisor_action: torch.Tensor,
                      actor_action: torch.Tensor, next_observation: torch.Tensor,
                      reward: torch.Tensor, terminated: torch.Tensor, *,
                      policy_ready: Callable[[], None] | None = None) -> UpdateStats:
        """:meth:`learn` on the tensors themselves (shapes [1, 5], [1, 2], [1, 2], [1, 5],
        [1, 1], [1, 1] bool): the trainer's path, with no TensorDict built per update.
        ``policy_ready`` is called once the policy is final (after step 3, the version
        counted): the critic's step 4 changes nothing a bidder acts on, so the trainer
        sends the bidder its next action (:meth:`next_actor_mean`) before it.

        Plain tensors rather than TensorDict modules and autograd (the same arithmetic:
        the results equal theirs bit for bit, tested): those cost about 3.4 ms an update
        on these small networks, this about 0.55. The normalised state is computed once, since
        no step changes the normaliser; each step's forward pass is its own, since each
        step moves the weights the next one uses."""
        inputs = (observation, supervisor_action, actor_action, next_observation, reward)
        if not all(bool(torch.isfinite(x).all()) for x in inputs):
            raise NonFiniteUpdate("a non-finite input (in float32): nothing learned")
        before = self._snapshot()
        self.norm.update(observation)
        both = self.norm(torch.stack([observation, next_observation]))  # (element-wise)
        z = both[0]
        supervised = self._supervised(z, supervisor_action)
        delta, target = self._td(both, reward, terminated)
        log_prob = self._policy_gradient(z, actor_action, delta)
        if not _finite(self._actor_flat, self.opt_supervised.sum, self.opt_policy.sum,
                       self.norm.mean, self.norm.m2, delta):
            self._restore(before)
            self.refused["actor"] += 1
            raise NonFiniteUpdate("the update would make the actor non-finite: undone, "
                                  "the last good weights kept")
        self.version += 1
        if policy_ready is not None:
            self._next_z = both[1]
            try:
                policy_ready()
            finally:
                self._next_z = None
        critic, value = self._critic(z, target)
        if not _finite(self._critic_flat, self.opt_critic.sum):
            # (the actor's step stands: it is final, and a bidder may act on it already)
            self._critic_flat.copy_(before[1])
            self.opt_critic.sum.copy_(before[4])
            self.opt_critic.steps = before[7]
            self.refused["critic"] += 1
            log.warning("version %d: the critic's step would make it non-finite: undone",
                        self.version)
            critic = value = None
        return UpdateStats(supervised_loss=supervised, critic_loss=critic,
                           delta=float(delta.sum()), value=value, log_prob=log_prob)

    def _snapshot(self) -> tuple:
        """Everything an update changes (cheap: a few thousand numbers)."""
        opts = (self.opt_supervised, self.opt_policy, self.opt_critic)
        return (self._actor_flat.clone(), self._critic_flat.clone(),
                *(o.sum.clone() for o in opts), *(o.steps for o in opts),
                self.norm.count.clone(), self.norm.mean.clone(), self.norm.m2.clone())

    def _restore(self, s: tuple) -> None:
        opts = (self.opt_supervised, self.opt_policy, self.opt_critic)
        self._actor_flat.copy_(s[0])
        self._critic_flat.copy_(s[1])
        for o, total, steps in zip(opts, s[2:5], s[5:8], strict=True):
            o.sum.copy_(total)
            o.steps = steps
        for buf, old in zip((self.norm.count, self.norm.mean, self.norm.m2), s[8:], strict=True):
            buf.copy_(old)

    def next_actor_mean(self) -> torch.Tensor:
        """Inside ``policy_ready`` (:meth:`learn_tensors`): the actor's mean for the
        transition's next observation from the final policy. Bit for bit
        ``actor_mean(next_observation)`` (tested): the normaliser has not moved since
        that state was normalised with the transition's, and the same layers run; the
        normalising is not done twice."""
        if self._next_z is None:
            raise RuntimeError("next_actor_mean is for policy_ready, inside learn_tensors")
        # (a fresh tensor: laid out in memory as the bidder's own normalised state is)
        return self._actor.forward(self._next_z.clone())[0]

    def supervised_step(self, td: TensorDict) -> float:
        """1. theta <- theta - beta_1 grad 1/2 |a_A(s) - a_S|^2."""
        return self._supervised(self.norm(td["observation"]), td["supervisor_action"])

    def td_error(self, td: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        """2. delta = r + gamma V(s') - V(s), and the target r + gamma V(s')."""
        both = self.norm(torch.stack([td["observation"], td["next", "observation"]]))
        return self._td(both, td["next", "reward"], td["next", "terminated"])

    def policy_gradient_step(self, td: TensorDict, delta: torch.Tensor) -> float:
        """3. theta <- theta + beta_2 delta grad ln pi(x | s) (x = the actor's action)."""
        return self._policy_gradient(self.norm(td["observation"]), td["actor_action"], delta)

    def critic_step(self, td: TensorDict, target: torch.Tensor) -> tuple[float, float]:
        """4. omega <- omega - alpha grad 1/2 (V(s) - target)^2 (semi-gradient: 1/2 delta^2)."""
        return self._critic(self.norm(td["observation"]), target)

    # ------------------------------------------------------------------ the four steps
    # Each: its forward pass through the network's layers called as functions, its
    # gradients by the backward pass written out (:class:`_MLP`: autograd's own backward
    # kernels in autograd's order, without its graph), its optimiser step.
    def _supervised(self, z: torch.Tensor, supervisor_action: torch.Tensor) -> float:
        loc, saved = self._actor.forward_saving(z)
        diff = loc - supervisor_action
        loss = 0.5 * diff.pow(2).sum()
        # d loss / d loc as autograd computes it: 0.5 * (2 * diff) (pow's backward)
        self.opt_supervised.step(self._actor.backward(saved, 0.5 * (2.0 * diff)))
        return float(loss)

    @torch.no_grad()
    def _td(self, both: torch.Tensor, reward: torch.Tensor,
            terminated: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # torchrl's TD0Estimator, written out: s and s' (normalised, ``both``) as one batch
        # of two through the critic, the target r + gamma (1 - terminated) V(s')
        # (td0_return_estimate's expression and dtypes), the advantage target - V(s).
        values = self._critic_mlp.forward(both)
        target = reward + self._gamma * (~terminated).int() * values[1]
        return target - values[0], target

    def _policy_gradient(self, z: torch.Tensor, actor_action: torch.Tensor,
                         delta: torch.Tensor) -> float:
        loc, saved = self._actor.forward_saving(z)
        # torch.distributions.Normal(loc, sigma).log_prob, its expression written out
        scale = torch.full_like(loc, self._sigma)
        two_var = 2 * scale**2
        diff = actor_action - loc
        log_prob = (-(diff ** 2) / two_var - scale.log() - _LOG_SQRT_2PI).sum(-1, keepdim=True)
        # loss = -(delta log_prob).sum(); d loss / d loc, autograd's chain of backward
        # steps: -delta through the sum, / two_var (div), negated (neg), times 2 diff
        # (pow), negated (the subtraction's second operand)
        grad_sq = -((-delta).expand_as(loc) / two_var)
        grad_loc = -(grad_sq * (2.0 * diff))
        self.opt_policy.step(self._actor.backward(saved, grad_loc))
        return float(log_prob.sum())

    def _critic(self, z: torch.Tensor, target: torch.Tensor) -> tuple[float, float]:
        value, saved = self._critic_mlp.forward_saving(z)
        diff = value - target
        loss = 0.5 * diff.pow(2).sum()
        self.opt_critic.step(self._critic_mlp.backward(saved, 0.5 * (2.0 * diff)))
        return float(loss), float(value.sum())


def _finite(*tensors: torch.Tensor) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
"""As torch.distributions.Normal.log_prob computes it."""


class _MLP:
    """An ``nn.Sequential`` of Linear layers and activations, as functions, with its
    backward pass for one input row written out.

    Autograd on networks this small spends most of its time building and walking its
    graph. The backward here calls the kernels autograd's formulas call, in the same
    order, so the gradients are the same to the bit (tested against autograd through
    torchrl's modules): per layer from the last, the activation's own backward kernel,
    the weight's gradient as the outer product g^T x (for one row every element is one
    product, whatever the matrix routine), the bias's g, and g W for the layer below.
    The gradients land in one flat buffer in the parameters' order, which
    :class:`trainer.optim.FlatAdagrad` takes as it is."""

    def __init__(self, net: nn.Sequential):
        mods = list(net)
        self.layers: list[tuple[torch.Tensor, torch.Tensor, _Activation | None]] = []
        for i, m in enumerate(mods):
            if isinstance(m, nn.Linear):
                act = _activation(mods[i + 1]) if i + 1 < len(mods) else None
                self.layers.append((m.weight, m.bias, act))
        if sum(len(list(m.parameters())) for m in mods) != 2 * len(self.layers):
            raise TypeError("an MLP of Linear layers and parameter-free activations only")
        # (the optimiser's layout: its flat tensor's, gaps included)
        offsets, n = flat_layout(list(net.parameters()))
        self.grad = torch.zeros(n)
        views = [self.grad[o:o + p.numel()].view_as(p)
                 for p, o in zip(net.parameters(), offsets, strict=True)]
        self._grads: list[tuple[torch.Tensor, torch.Tensor]] = list(zip(views[::2], views[1::2],
                                                                         strict=True))

    @torch.no_grad()
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for weight, bias, act in self.layers:
            x = F.linear(x, weight, bias)
            if act is not None:
                x = act.forward(x)
        return x

    @torch.no_grad()
    def forward_saving(self, x: torch.Tensor) -> tuple[torch.Tensor, list[tuple[torch.Tensor, ...]]]:
        """The output, and each layer's (input, pre-activation, output) for :meth:`backward`."""
        if x.shape[0] != 1:
            raise ValueError(f"the written-out backward takes one row, not {x.shape[0]}")
        saved = []
        for weight, bias, act in self.layers:
            pre = F.linear(x, weight, bias)
            out = act.forward(pre) if act is not None else pre
            saved.append((x, pre, out))
            x = out
        return x, saved

    @torch.no_grad()
    def backward(self, saved: list[tuple[torch.Tensor, ...]], grad_out: torch.Tensor) -> torch.Tensor:
        """The gradient of the loss with respect to every parameter (the flat buffer,
        overwritten), given its gradient ``grad_out`` with respect to the output."""
        g = grad_out
        for i in range(len(self.layers) - 1, -1, -1):
            weight, _, act = self.layers[i]
            x, pre, out = saved[i]
            if act is not None:
                g = act.backward(g, pre, out)
            grad_weight, grad_bias = self._grads[i]
            torch.mul(g.t(), x, out=grad_weight)
            grad_bias.copy_(g[0])
            if i:
                g = torch.mm(g, weight)
        return self.grad


@dataclass(frozen=True)
class _Activation:
    """An activation and its backward as autograd computes it (derivatives.yaml)."""

    forward: Callable[[torch.Tensor], torch.Tensor]
    backward: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
    """(grad, pre-activation, output) -> grad of the pre-activation."""


_aten = torch.ops.aten


def _activation(m: nn.Module) -> _Activation:
    if isinstance(m, nn.LeakyReLU):
        slope = m.negative_slope
        return _Activation(lambda x: F.leaky_relu(x, slope),
                           lambda g, pre, out: _aten.leaky_relu_backward(g, pre, slope, False))
    if isinstance(m, nn.ReLU):
        return _Activation(F.relu, lambda g, pre, out: _aten.threshold_backward(g, out, 0))
    if isinstance(m, nn.Tanh):
        return _Activation(torch.tanh, lambda g, pre, out: _aten.tanh_backward(g, out))
    raise TypeError(f"no functional form for {type(m).__name__}")
