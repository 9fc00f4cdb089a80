"""The policy networks, in plain torch: what a bidder needs to act on published weights.

The learners (:mod:`trainer.supervised_ac`, :mod:`trainer.residual`) build their actors
here, and the bidder's copy of the policy (:class:`trainer.weights.PolicyHolder`) builds
the same, without importing the learners' TensorDict and torchrl machinery (a bidder
process stays a third smaller), and only when it must run the actor itself.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from foundation.config import ResidualConfig, SupervisedACConfig
from trainer.spec import ACT_DIM, OBS_DIM, RESIDUAL_ACT_DIM, RESIDUAL_OBS_DIM

__all__ = ["ACT_DIM", "OBS_DIM", "RESIDUAL_ACT_DIM", "RESIDUAL_OBS_DIM", "RunningNorm",
           "actor_mean", "actor_network", "mlp", "residual_actor", "scaled"]

_ACTIVATIONS = {"leaky_relu": nn.LeakyReLU, "relu": nn.ReLU, "tanh": nn.Tanh}


class RunningNorm(nn.Module):
    """Online mean and variance (Welford), in float64 buffers: part of the weights.

    The normalised value is clipped to [-``clip``, ``clip``]: in the first intervals the
    statistics rest on a sample or two (at the first, none: the raw MW and MWh went
    through, and the actor's MW reached -4e6, its loss -1e11), and no input should be
    more than a few standard deviations out anyway.

    The arithmetic runs in numpy on the buffers' memory: five numbers, for which each
    torch operation costs microseconds and each numpy one a fraction. Both do IEEE
    float64 element-wise (add, subtract, multiply, divide, square root, each correctly
    rounded) and the same rounding to float32, so the values are torch's own bit for bit
    (tested against the torch expressions, ``tests/reference/supervised_ac.py``)."""

    def __init__(self, dim: int, eps: float = 1e-8, clip: float = 5.0):
        super().__init__()
        self.eps = eps
        self.clip = clip
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(dim, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        # (the buffers' numpy views are taken afresh: loading a state dict copies into the
        # buffers, but anything that replaced one would leave an old view stale)
        count, mean, m2 = self.count.numpy(), self.mean.numpy(), self.m2.numpy()
        rows = x.detach().numpy().astype(np.float64).reshape(-1, mean.size)
        for row in rows:
            count += 1
            d = row - mean
            mean += d / count
            m2 += d * (row - mean)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        count, mean = float(self.count), self.mean.numpy()
        if count < 2:
            std = np.ones_like(mean)
        else:
            std = np.maximum(np.sqrt(self.m2.numpy() / (count - 1)), math.sqrt(self.eps))
        if count < 1:
            mean = np.zeros_like(mean)
        z = (x.detach().numpy().astype(np.float64) - mean) / std
        # into torch's own allocation (aligned as every other tensor the layers see)
        out = torch.empty(z.shape, dtype=torch.float32)
        np.copyto(out.numpy(), np.clip(z, -self.clip, self.clip), casting="same_kind")
        return out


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
