"""The policy networks, in plain torch: what a bidder needs to act on published weights.

The learners (:mod:`trainer.supervised_ac`, :mod:`trainer.residual`) build their actors
here, and the bidder's copy of the policy (:class:`trainer.weights.PolicyHolder`) builds
the same, without importing the learners' TensorDict and torchrl machinery (a bidder
process stays a third smaller).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from foundation.config import ResidualConfig, SupervisedACConfig

__all__ = ["ACT_DIM", "OBS_DIM", "RESIDUAL_ACT_DIM", "RESIDUAL_OBS_DIM", "RunningNorm",
           "actor_mean", "actor_network", "mlp", "residual_actor", "scaled"]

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
    return mlp(OBS_DIM, config.actor_hidden, ACT_DIM, config.activation)


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str) -> nn.Sequential:
    """Linear layers of the ``hidden`` widths, each followed by ``activation``, then a
    linear output: both learners' networks."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), _ACTIVATIONS[activation]()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


RESIDUAL_OBS_DIM = 9
"""The residual learner's features (:mod:`trainer.residual`)."""
RESIDUAL_ACT_DIM = 2


def residual_actor(config: ResidualConfig) -> nn.Sequential:
    """observation -> correction in [-1, 1]^2 (MW, price; times their largest size). The
    last layer starts at zero: the first policy corrects nothing (the supervisor's bid)."""
    net = mlp(RESIDUAL_OBS_DIM, config.hidden, RESIDUAL_ACT_DIM, "relu")
    nn.init.zeros_(net[-1].weight)
    nn.init.zeros_(net[-1].bias)
    return nn.Sequential(*net, nn.Tanh())


def scaled(x: float, scale: float) -> float:
    """A feature: ``x / scale`` clipped to [-5, 5] (NaN: 0)."""
    v = x / scale
    return 0.0 if math.isnan(v) else max(-5.0, min(5.0, v))
