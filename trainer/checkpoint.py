"""Trainer checkpoints: every tensor in one safetensors file, the rest in its metadata.

Networks, the state normaliser (``supervised_ac``) or the replay buffer and its sampler's
generator (``residual_ac``), and the optimisers' state are tensors; the version,
the transitions already learned (so that a resumed trainer counts none twice) and a
fingerprint of the learner's config go into the file's string metadata as JSON. Written
to a temporary file and renamed, so a kill mid-write leaves the previous checkpoint.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import msgspec
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from trainer.learners import Learner
from trainer.supervised_ac import SupervisedAC

__all__ = ["CheckpointError", "load_checkpoint", "save_checkpoint"]


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be resumed from (the reason is the text)."""


def _fingerprint(learner: Learner) -> str:
    return type(learner).__name__ + msgspec.json.encode(learner.config).decode()


def _optimisers(learner: Learner) -> dict[str, torch.optim.Optimizer]:
    if not isinstance(learner, SupervisedAC):  # the residual learner
        return {"actor": learner.opt_actor, "critic": learner.opt_critic}
    return {"supervised": learner.opt_supervised, "policy": learner.opt_policy,
            "critic": learner.opt_critic}


def _modules(learner: Learner) -> tuple[tuple[str, torch.nn.Module], ...]:
    if not isinstance(learner, SupervisedAC):  # the residual learner
        return (("actor", learner.actor_net), ("critic", learner.critic_net))
    return (("actor", learner.actor_net), ("critic", learner.critic_net), ("norm", learner.norm))


def save_checkpoint(path: Path, learner: Learner, learned: set[tuple[str, int]]) -> None:
    """Every tensor of ``learner`` and the transitions it holds, written atomically;
    :class:`CheckpointError` (nothing written) when a tensor is not finite."""
    tensors: dict[str, torch.Tensor] = {}
    for prefix, module in _modules(learner):
        for k, v in module.state_dict().items():
            tensors[f"{prefix}.{k}"] = v.detach().clone().contiguous()
    if not isinstance(learner, SupervisedAC):  # the residual learner's replay buffer
        tensors.update({f"buffer.{k}": v for k, v in learner.buffer_tensors().items()})
    for name, opt in _optimisers(learner).items():
        for idx, state in opt.state_dict()["state"].items():
            for k, v in state.items():
                tensors[f"opt.{name}.{idx}.{k}"] = torch.as_tensor(v).clone().contiguous()
    bad = [k for k, v in tensors.items()
           if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:  # never written: a restart would resume the poison
        raise CheckpointError(f"{path}: not written, {', '.join(bad[:3])} not finite "
                              "(the last checkpoint stays)")
    meta = {"version": str(learner.version), "config": _fingerprint(learner),
            "learned": json.dumps(sorted(learned))}
    tmp = path.with_suffix(".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(tmp), metadata=meta)
    os.replace(tmp, path)


def load_checkpoint(path: Path, learner: Learner) -> set[tuple[str, int]]:
    """Restore ``learner`` from ``path``; returns the transitions it had learned."""
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as exc:  # safetensors raises several types for a bad file
        raise CheckpointError(f"{path}: unreadable checkpoint ({exc})") from exc
    if meta.get("config") != _fingerprint(learner):
        raise CheckpointError(f"{path}: written with another learner config")
    for prefix, module in _modules(learner):
        module.load_state_dict({k[len(prefix) + 1:]: v for k, v in tensors.items()
                                if k.startswith(prefix + ".")})
    if not isinstance(learner, SupervisedAC):  # the residual learner
        learner.load_buffer_tensors({k[7:]: v for k, v in tensors.items()
                                     if k.startswith("buffer.")})
    for name, opt in _optimisers(learner).items():
        sd = opt.state_dict()
        state: dict[int, dict[str, torch.Tensor]] = {}
        for k, v in tensors.items():
            if k.startswith(f"opt.{name}."):
                _, _, idx, key = k.split(".", 3)
                state.setdefault(int(idx), {})[key] = v
        sd["state"] = state
        opt.load_state_dict(sd)
    learner.version = int(meta["version"])
    return {(e, int(i)) for e, i in json.loads(meta["learned"])}
