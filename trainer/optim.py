"""Adagrad on one flat buffer: ``torch.optim.Adagrad``'s arithmetic in three tensor ops.

The paper's learner takes three optimiser steps per transition on networks of a few
thousand weights; ``torch.optim.Adagrad`` spends most of its time there in Python, four
tensor operations for each of the twelve parameters. Here a network's parameters are
views into one flat tensor (:func:`flatten_parameters`), so a step is one ``addcmul_``,
one ``sqrt``/``add_`` and one ``addcdiv_`` over all of them: the same element-wise
operations in the same order as torch's single-tensor Adagrad, so the same weights bit
for bit (tested over thousands of updates against ``torch.optim.Adagrad``).

Only what the learner uses: no learning-rate decay, no weight decay, dense gradients.
``state_dict`` has torch's per-parameter layout (``sum``, ``step``), so checkpoints keep
their format.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["FlatAdagrad", "flatten_parameters"]


def flatten_parameters(module: nn.Module) -> torch.Tensor:
    """Move ``module``'s parameters into one flat tensor (returned) and make each a view
    into it; their values are unchanged. Loading a state dict later copies into the views."""
    params = list(module.parameters())
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    offset = 0
    for p in params:
        n = p.numel()
        p.data = flat[offset:offset + n].view_as(p)
        offset += n
    return flat


class FlatAdagrad:
    """Adagrad (``lr``, ``eps``; accumulator from zero) on the parameters of ``module``,
    which :func:`flatten_parameters` has flattened into ``flat``."""

    def __init__(self, module: nn.Module, flat: torch.Tensor, lr: float, eps: float = 1e-10):
        self.params = list(module.parameters())
        if not self.params or self.params[0].data.data_ptr() != flat.data_ptr() or \
                sum(p.numel() for p in self.params) != flat.numel():
            raise ValueError("flatten_parameters(module) first: its parameters are not "
                             "views into this flat tensor")
        self.flat = flat
        self.lr = lr
        self.eps = eps
        self.sum = torch.zeros_like(flat)
        self.steps = 0

    @torch.no_grad()
    def step(self, grad: torch.Tensor | Sequence[torch.Tensor]) -> None:
        """One step along ``grad``: flat (in the parameters' order), or one per parameter
        (``torch.autograd.grad``'s order)."""
        if not isinstance(grad, torch.Tensor):
            grad = torch.cat([g.reshape(-1) for g in grad])
        self.steps += 1
        self.sum.addcmul_(grad, grad, value=1)
        std = self.sum.sqrt().add_(self.eps)
        # torch: clr = lr / (1 + (step - 1) * lr_decay), with lr_decay 0 exactly lr.
        self.flat.addcdiv_(grad, std, value=-(self.lr / 1.0))

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, object]:
        """torch.optim.Adagrad's layout: ``state[i] = {"sum", "step"}`` per parameter."""
        state: dict[int, dict[str, torch.Tensor]] = {}
        offset = 0
        for i, p in enumerate(self.params):
            n = p.numel()
            state[i] = {"sum": self.sum[offset:offset + n].view_as(p).clone(),
                        "step": torch.tensor(float(self.steps))}
            offset += n
        return {"state": state, "param_groups": [{"lr": self.lr, "eps": self.eps,
                                                   "params": list(range(len(self.params)))}]}

    def load_state_dict(self, state_dict: dict[str, object]) -> None:
        state = state_dict["state"]
        assert isinstance(state, dict)
        if not state:  # saved before the first step
            self.sum.zero_()
            self.steps = 0
            return
        if set(state) != set(range(len(self.params))):
            raise ValueError(f"optimiser state for parameters {sorted(state)}, this one has "
                             f"{len(self.params)}")
        offset = 0
        for i, p in enumerate(self.params):
            n = p.numel()
            self.sum[offset:offset + n] = state[i]["sum"].reshape(-1)
            offset += n
        self.steps = int(float(state[0]["step"]))
