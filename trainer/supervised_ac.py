"""The paper's Supervised Actor-Critic (``supervised_ac``), read top to bottom.

Not torchrl's ``SACLoss`` (that is the *Soft* Actor-Critic, another algorithm).

Networks (torchrl modules, TensorDict keys as the contract):

- ``observation`` (5 raw features, below) -> :class:`RunningNorm` -> ``observation_norm``;
- actor: ``observation_norm`` -> MLP (``actor_hidden``, LeakyReLU) -> ``loc`` (normalised
  [power, price]) with a fixed ``scale`` = sigma: a Gaussian policy pi(a|s) =
  N(loc(s), sigma^2) (a :class:`torchrl.modules.ProbabilisticActor`);
- critic: ``observation_norm`` -> MLP (``critic_hidden``) -> ``state_value`` (a
  :class:`torchrl.modules.ValueOperator`).

Observation (the paper's state): [price forecast of the interval $/MWh, last clearing
price $/MWh, state of energy MWh, step of day, demand forecast MW]. Actions are
normalised: power / ``power_scale_mw`` (+ generate, - charge), price /
``price_scale_aud_per_mwh``.

The updates of one transition t (Algorithm 1 of the paper), in :meth:`SupervisedAC.learn`:

1. supervised:      theta <- theta - beta_1 grad 1/2 |loc(s_t) - a_S,t|^2
2. TD error:        delta = r_t + gamma V(s_t+1) - V(s_t)        (torchrl's TD0Estimator)
3. policy gradient: theta <- theta + beta_2 delta grad ln pi(x_t | s_t), x_t = a_A + a_E
4. critic:          omega <- omega - alpha grad 1/2 delta^2       (semi-gradient)

each with its own Adagrad optimiser, gradients zeroed before every step. Algorithm 1
takes step 1 just before acting at t; here it is taken with the others once t's outcome
is known, so that the bidder never learns (it only acts on published weights) and the
distributed run can equal the in-process one. The running normaliser takes s_t in at
the same time: the policy acting at t has seen s_0..s_t-1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from foundation.config import SupervisedACConfig

__all__ = ["OBS_DIM", "ACT_DIM", "RunningNorm", "SupervisedAC", "UpdateStats", "actor_mean",
           "actor_network", "transition_tensordict"]

OBS_DIM = 5
ACT_DIM = 2

_ACTIVATIONS = {"leaky_relu": nn.LeakyReLU, "relu": nn.ReLU, "tanh": nn.Tanh}


class RunningNorm(nn.Module):
    """Online mean and variance (Welford), in float64 buffers: part of the weights.

    The normalised value is clipped to [-``clip``, ``clip``]: in the first intervals the
    statistics rest on a sample or two (at the first, none: the raw MW and MWh went
    through, and the actor's MW reached -4e6, its loss -1e11), and no input should be
    more than a few standard deviations out anyway."""

    def __init__(self, dim: int, eps: float = 1e-8, clip: float = 5.0):
        super().__init__()
        self.eps = eps
        self.clip = clip
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(dim, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.detach().to(torch.float64).reshape(-1, self.mean.numel())
        for row in x:
            self.count += 1
            d = row - self.mean
            self.mean += d / self.count
            self.m2 += d * (row - self.mean)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.count < 2:
            std = torch.ones_like(self.mean)
        else:
            std = torch.sqrt(self.m2 / (self.count - 1)).clamp_min(math.sqrt(self.eps))
        mean = self.mean if self.count >= 1 else torch.zeros_like(self.mean)
        z = (x.to(torch.float64) - mean) / std
        return z.clamp(-self.clip, self.clip).to(torch.float32)


@torch.no_grad()
def actor_mean(norm: RunningNorm, net: nn.Module, observation: torch.Tensor) -> torch.Tensor:
    """The actor's mean for one raw observation: one function for the learner and for the
    bidder's copy of the policy, so that both compute it bit for bit alike."""
    return net(norm(observation.reshape(1, OBS_DIM).float()))[0]


def actor_network(config: SupervisedACConfig) -> nn.Sequential:
    return _mlp(config.actor_hidden, ACT_DIM, config.activation)


def _mlp(sizes: tuple[int, ...], out: int, activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    prev = OBS_DIM
    for width in sizes:
        layers += [nn.Linear(prev, width), _ACTIVATIONS[activation]()]
        prev = width
    layers.append(nn.Linear(prev, out))
    return nn.Sequential(*layers)


class _LocScale(nn.Module):
    """The actor head: the MLP's output is the mean; the scale is the fixed sigma."""

    def __init__(self, net: nn.Module, sigma: float):
        super().__init__()
        self.net = net
        self.sigma = max(sigma, 1e-6)  # a zero sigma still needs a proper density

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.net(obs)
        return loc, torch.full_like(loc, self.sigma)


@dataclass(frozen=True)
class UpdateStats:
    """What one :meth:`SupervisedAC.learn` did (the training metrics)."""

    supervised_loss: float
    critic_loss: float
    delta: float
    value: float
    log_prob: float


def transition_tensordict(msg) -> TensorDict:
    """A :class:`gateway.messages.Transition` as the learner's TensorDict (batch 1)."""
    f32 = torch.float32
    return TensorDict({
        "observation": torch.tensor([msg.observation], dtype=f32),
        "supervisor_action": torch.tensor([msg.supervisor_action], dtype=f32),
        "actor_action": torch.tensor([msg.actor_action], dtype=f32),
        "next": {
            "observation": torch.tensor([msg.next_observation], dtype=f32),
            "reward": torch.tensor([[msg.reward]], dtype=f32),
            "done": torch.tensor([[msg.terminal]]),
            "terminated": torch.tensor([[msg.terminal]]),
        },
    }, batch_size=[1])


class SupervisedAC:
    """Networks, optimisers and the updates. Deterministic given ``seed``."""

    def __init__(self, config: SupervisedACConfig, seed: int = 0):
        from torchrl.modules import ProbabilisticActor, ValueOperator
        from torchrl.objectives.value import TD0Estimator

        self.config = config
        torch.manual_seed(seed)  # the one seeding point of the networks' initial weights
        self.norm = RunningNorm(OBS_DIM, clip=config.normaliser_clip)
        normalise = TensorDictModule(self.norm, in_keys=["observation"],
                                     out_keys=["observation_norm"])
        self.actor_net = actor_network(config)
        self.critic_net = _mlp(config.critic_hidden, 1, config.activation)
        head = TensorDictModule(_LocScale(self.actor_net, config.exploration_sigma),
                                in_keys=["observation_norm"], out_keys=["loc", "scale"])
        self.actor = ProbabilisticActor(
            TensorDictSequential(normalise, head), in_keys=["loc", "scale"],
            distribution_class=torch.distributions.Normal, return_log_prob=False)
        self.critic = TensorDictSequential(normalise, ValueOperator(
            self.critic_net, in_keys=["observation_norm"], out_keys=["state_value"]))
        self.td0 = TD0Estimator(gamma=config.gamma, value_network=self.critic)
        opt = torch.optim.Adagrad
        self.opt_supervised = opt(self.actor_net.parameters(), lr=config.supervised_lr)
        self.opt_policy = opt(self.actor_net.parameters(), lr=config.policy_gradient_lr)
        self.opt_critic = opt(self.critic_net.parameters(), lr=config.critic_lr)
        self.version = 0
        """Number of transitions learned from: the policy version."""

    # ------------------------------------------------------------------ acting
    def actor_mean(self, observation: torch.Tensor) -> torch.Tensor:
        """a_A: the actor's mean action (normalised) for one raw observation."""
        return actor_mean(self.norm, self.actor_net, observation)

    @torch.no_grad()
    def value(self, observation: torch.Tensor) -> float:
        td = TensorDict({"observation": observation.reshape(1, OBS_DIM).float()}, [1])
        return float(self.critic(td)["state_value"][0, 0])

    # ------------------------------------------------------------------ learning
    def learn(self, transition: TensorDict) -> UpdateStats:
        """Steps 1-4 above on one transition (batch size 1). Keys: ``observation``,
        ``supervisor_action``, ``actor_action`` (x_t), ``("next", "observation")``,
        ``("next", "reward")``, ``("next", "done")``, ``("next", "terminated")``."""
        td = transition.clone(False)
        self.norm.update(td["observation"])
        supervised = self.supervised_step(td)
        delta, target = self.td_error(td)
        log_prob = self.policy_gradient_step(td, delta)
        critic, value = self.critic_step(td, target)
        self.version += 1
        return UpdateStats(supervised_loss=supervised, critic_loss=critic,
                           delta=float(delta.sum()), value=value, log_prob=log_prob)

    def supervised_step(self, td: TensorDict) -> float:
        """1. theta <- theta - beta_1 grad 1/2 |a_A(s) - a_S|^2."""
        self.opt_supervised.zero_grad(set_to_none=True)
        loc = self.actor.module[0](td.select("observation").clone())["loc"]
        loss = 0.5 * (loc - td["supervisor_action"]).pow(2).sum()
        loss.backward()
        self.opt_supervised.step()
        return float(loss.detach())

    def td_error(self, td: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        """2. delta = r + gamma V(s') - V(s) (torchrl's TD(0) estimator), and the target."""
        work = td.select("observation", ("next", "observation"), ("next", "reward"),
                         ("next", "done"), ("next", "terminated")).clone()
        with torch.no_grad():
            self.td0(work)
        return work["advantage"].detach(), work["value_target"].detach()

    def policy_gradient_step(self, td: TensorDict, delta: torch.Tensor) -> float:
        """3. theta <- theta + beta_2 delta grad ln pi(x | s) (x = the actor's action)."""
        self.opt_policy.zero_grad(set_to_none=True)
        dist = self.actor.get_dist(td.select("observation").clone())
        log_prob = dist.log_prob(td["actor_action"]).sum(-1, keepdim=True)
        (-(delta * log_prob).sum()).backward()
        self.opt_policy.step()
        return float(log_prob.detach().sum())

    def critic_step(self, td: TensorDict, target: torch.Tensor) -> tuple[float, float]:
        """4. omega <- omega - alpha grad 1/2 (V(s) - target)^2 (semi-gradient: 1/2 delta^2)."""
        self.opt_critic.zero_grad(set_to_none=True)
        value = self.critic(td.select("observation").clone())["state_value"]
        loss = 0.5 * (value - target).pow(2).sum()
        loss.backward()
        self.opt_critic.step()
        return float(loss.detach()), float(value.detach().sum())
