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

__all__ = ["ALIGN", "FlatAdagrad", "flatten_parameters", "flat_layout"]

ALIGN = 16
"""Each parameter's view into the flat tensor starts at a multiple of this many elements
(64 bytes of float32, as torch aligns a tensor of its own). torch's matrix routines,
vectorised for AVX-512, split a row at the vector boundary and sum the parts in an order
that depends on where the row starts: on a Zen 5 a weight matrix 4 bytes off its
alignment gives other last bits than the same weights in a tensor of their own (the
bidder's copy of the policy), where on the machines before it did not."""


def flat_layout(params: Sequence[torch.Tensor]) -> tuple[list[int], int]:
    """Where each of ``params`` starts in the flat tensor (elements), and its length: each
    start a multiple of :data:`ALIGN`; the gaps are zeros and stay zero (their gradients
    are zero, so Adagrad moves them by 0 / eps)."""
    offsets, n = [], 0
    for p in params:
        offsets.append(n)
        n += -(-p.numel() // ALIGN) * ALIGN
    return offsets, n


def flatten_parameters(module: nn.Module) -> torch.Tensor:
    """Move ``module``'s parameters into one flat tensor (returned) and make each a view
    into it (:func:`flat_layout`); their values are unchanged. Loading a state dict later
    copies into the views."""
    params = list(module.parameters())
    offsets, n = flat_layout(params)
    flat = torch.zeros(n, dtype=params[0].dtype if params else torch.float32)
    for p, offset in zip(params, offsets, strict=True):
        view = flat[offset:offset + p.numel()].view_as(p)
        view.copy_(p.detach())
        p.data = view
    return flat


class FlatAdagrad:
    """Adagrad (``lr``, ``eps``; accumulator from zero) on the parameters of ``module``,
    which :func:`flatten_parameters` has flattened into ``flat``."""

    def __init__(self, module: nn.Module, flat: torch.Tensor, lr: float, eps: float = 1e-10):
        self.params = list(module.parameters())
        self.offsets, n = flat_layout(self.params)
        size = flat.element_size()
        if not self.params or n != flat.numel() or any(
                p.data.data_ptr() != flat.data_ptr() + o * size
                for p, o in zip(self.params, self.offsets, strict=True)):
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
            parts, grad = grad, torch.zeros_like(self.flat)
            for g, o in zip(parts, self.offsets, strict=True):
                grad[o:o + g.numel()] = g.reshape(-1)
        self.steps += 1
        self.sum.addcmul_(grad, grad, value=1)
        std = self.sum.sqrt().add_(self.eps)
        # torch: clr = lr / (1 + (step - 1) * lr_decay), with lr_decay 0 exactly lr.
        self.flat.addcdiv_(grad, std, value=-(self.lr / 1.0))

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, object]:
        """torch.optim.Adagrad's layout: ``state[i] = {"sum", "step"}`` per parameter."""
        state: dict[int, dict[str, torch.Tensor]] = {}
        for i, (p, o) in enumerate(zip(self.params, self.offsets, strict=True)):
            state[i] = {"sum": self.sum[o:o + p.numel()].view_as(p).clone(),
                        "step": torch.tensor(float(self.steps))}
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
        for i, (p, o) in enumerate(zip(self.params, self.offsets, strict=True)):
            self.sum[o:o + p.numel()] = state[i]["sum"].reshape(-1)
        self.steps = int(float(state[0]["step"]))
