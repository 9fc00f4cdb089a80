"""trainer.optim.FlatAdagrad takes torch.optim.Adagrad's steps, bit for bit, and its
state round-trips through torch's state-dict layout (what checkpoints hold)."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from trainer.optim import FlatAdagrad, flatten_parameters


def net() -> nn.Sequential:
    torch.manual_seed(1)
    return nn.Sequential(nn.Linear(5, 20), nn.LeakyReLU(), nn.Linear(20, 7), nn.Tanh(),
                         nn.Linear(7, 2))


def loss(m: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return (m(x) - torch.tensor([0.3, -1.2])).pow(2).sum()


def test_flat_adagrad_equals_torch_adagrad_bit_for_bit() -> None:
    ours, ref = net(), net()
    flat = flatten_parameters(ours)
    for a, b in zip(ours.parameters(), ref.parameters(), strict=True):
        assert torch.equal(a, b)  # flattening kept the values
    opt = FlatAdagrad(ours, flat, lr=0.05)
    ref_opt = torch.optim.Adagrad(ref.parameters(), lr=0.05)
    gen = torch.Generator().manual_seed(0)
    for _ in range(300):
        x = torch.randn(3, 5, generator=gen) * 10
        opt.step(torch.autograd.grad(loss(ours, x), tuple(ours.parameters())))
        ref_opt.zero_grad()
        loss(ref, x).backward()
        ref_opt.step()
    for a, b in zip(ours.parameters(), ref.parameters(), strict=True):
        assert torch.equal(a, b)
    assert any(not torch.equal(a, b) for a, b in zip(ours.parameters(), net().parameters(),
                                                     strict=True))  # they did move


def test_state_dict_has_torch_layout_and_round_trips() -> None:
    m = net()
    opt = FlatAdagrad(m, flatten_parameters(m), lr=0.1)
    ref = torch.optim.Adagrad(copy.deepcopy(m).parameters(), lr=0.1)
    x = torch.ones(1, 5)
    opt.step(torch.autograd.grad(loss(m, x), tuple(m.parameters())))
    sd = opt.state_dict()
    assert set(sd["state"]) == set(ref.state_dict()["state"])
    for i, st in sd["state"].items():
        assert set(st) == {"sum", "step"} and st["sum"].shape == ref.state_dict()["state"][i]["sum"].shape
    other = FlatAdagrad(m2 := net(), flatten_parameters(m2), lr=0.1)
    other.load_state_dict(sd)
    assert torch.equal(other.sum, opt.sum) and other.steps == 1
    other.load_state_dict({"state": {}})
    assert other.sum.abs().sum() == 0 and other.steps == 0
    with pytest.raises(ValueError, match="parameters"):
        other.load_state_dict({"state": {0: sd["state"][0]}})


def test_refuses_parameters_not_flattened() -> None:
    m = net()
    with pytest.raises(ValueError, match="flatten_parameters"):
        FlatAdagrad(m, torch.zeros(sum(p.numel() for p in m.parameters())), lr=0.1)


def test_flattened_parameters_compute_as_tensors_of_their_own_bit_for_bit() -> None:
    """Each view starts 64 bytes aligned, as a tensor of its own does: vectorised matrix
    routines sum a row in an order that depends on where it starts, and the bidder runs
    the policy on weights in tensors of their own (trainer.holder)."""
    ours, own = net(), net()
    flatten_parameters(ours)
    for p in ours.parameters():
        assert p.data_ptr() % 64 == 0
    gen = torch.Generator().manual_seed(3)
    for rows in (1, 2, 3):
        for _ in range(50):
            x = torch.randn(rows, 5, generator=gen) * 10
            with torch.no_grad():
                assert torch.equal(ours(x), own(x))
