"""The paper learner's updates through torchrl's TensorDict modules, TD0Estimator and
``torch.optim.Adagrad``: what ``trainer.supervised_ac`` ran before its updates went to
plain tensors. The tests check the two bit for bit; ``make bench`` times both."""

from __future__ import annotations

import copy
import math

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives.value import TD0Estimator

from trainer.supervised_ac import SupervisedAC

__all__ = ["ModuleLearner", "TorchRunningNorm"]


class _LocScale(nn.Module):
    """The actor head: the MLP's output is the mean; the scale is the fixed sigma."""

    def __init__(self, net: nn.Module, sigma: float):
        super().__init__()
        self.net = net
        self.sigma = max(sigma, 1e-6)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.net(obs)
        return loc, torch.full_like(loc, self.sigma)


class TorchRunningNorm(nn.Module):
    """``trainer.networks.RunningNorm``'s arithmetic in torch operations (what it ran
    before it went to numpy), on the same buffers: the reference it is checked against,
    and the normaliser inside the reference modules (torchrl's value estimator calls the
    critic through functorch, whose tensors have no numpy view)."""

    def __init__(self, source: nn.Module):
        super().__init__()
        self.eps, self.clip = source.eps, source.clip
        for name, buf in source.named_buffers():
            self.register_buffer(name, buf.detach().clone())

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


class ModuleLearner:
    """A copy of ``learner`` (its weights and normaliser as they are now) that learns
    through torchrl's modules: observation -> normaliser -> ``observation_norm`` ->
    a ``ProbabilisticActor`` (loc, scale: Normal) and a ``ValueOperator``
    (``state_value``)."""

    def __init__(self, learner: SupervisedAC):
        self.ref = ref = copy.deepcopy(learner)
        ref.norm = TorchRunningNorm(learner.norm)
        cfg = learner.config
        normalise = TensorDictModule(ref.norm, in_keys=["observation"],
                                     out_keys=["observation_norm"])
        head = TensorDictModule(_LocScale(ref.actor_net, cfg.exploration_sigma),
                                in_keys=["observation_norm"], out_keys=["loc", "scale"])
        self.actor = ProbabilisticActor(
            TensorDictSequential(normalise, head), in_keys=["loc", "scale"],
            distribution_class=torch.distributions.Normal, return_log_prob=False)
        self.critic = TensorDictSequential(normalise, ValueOperator(
            ref.critic_net, in_keys=["observation_norm"], out_keys=["state_value"]))
        self.opt_sup = torch.optim.Adagrad(ref.actor_net.parameters(), lr=cfg.supervised_lr)
        self.opt_pg = torch.optim.Adagrad(ref.actor_net.parameters(), lr=cfg.policy_gradient_lr)
        self.opt_critic = torch.optim.Adagrad(ref.critic_net.parameters(), lr=cfg.critic_lr)
        self.td0 = TD0Estimator(gamma=cfg.gamma, value_network=self.critic)

    def learn(self, td: TensorDict) -> tuple[float, float, float, float, float]:
        """(supervised loss, critic loss, delta, value, log prob), as UpdateStats has them."""
        ref = self.ref
        ref.norm.update(td["observation"])
        self.opt_sup.zero_grad(set_to_none=True)
        loc = self.actor.module[0](td.select("observation").clone())["loc"]
        sup_loss = 0.5 * (loc - td["supervisor_action"]).pow(2).sum()
        sup_loss.backward()
        self.opt_sup.step()
        work = td.select("observation", ("next", "observation"), ("next", "reward"),
                         ("next", "done"), ("next", "terminated")).clone()
        with torch.no_grad():
            self.td0(work)
        delta, target = work["advantage"], work["value_target"]
        self.opt_pg.zero_grad(set_to_none=True)
        log_prob = self.actor.get_dist(td.select("observation").clone()).log_prob(
            td["actor_action"]).sum(-1, keepdim=True)
        (-(delta * log_prob).sum()).backward()
        self.opt_pg.step()
        self.opt_critic.zero_grad(set_to_none=True)
        value = self.critic(td.select("observation").clone())["state_value"]
        critic_loss = 0.5 * (value - target).pow(2).sum()
        critic_loss.backward()
        self.opt_critic.step()
        return (float(sup_loss.detach()), float(critic_loss.detach()), float(delta.sum()),
                float(value.detach().sum()), float(log_prob.detach().sum()))

    def tensors(self) -> list[torch.Tensor]:
        r = self.ref
        return [*r.actor_net.parameters(), *r.critic_net.parameters(), *r.norm.buffers()]
