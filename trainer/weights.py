"""Policy weights on the wire, the trainer's side: a learner's tensors as safetensors
bytes with a SHA-256 (:func:`encode_weights`). The bidder's side, which validates them
before use without torch, is :mod:`trainer.holder` (re-exported here).
"""

from __future__ import annotations

import json
import struct
import weakref
from typing import TYPE_CHECKING

import torch
from safetensors.torch import save as st_save

from gateway.messages import PolicyWeights
from trainer.holder import PolicyHolder, WeightsError, weights_digest
from trainer.networks import RunningNorm

if TYPE_CHECKING:  # the residual learner imports torchrl and tensordict, which a bidder
    from trainer.residual import ResidualLearner  # need not
    from trainer.supervised_ac import SupervisedAC

__all__ = ["PolicyHolder", "WeightsError", "encode_weights", "learner_policy_tensors",
           "policy_tensors", "weights_digest"]


def policy_tensors(norm: RunningNorm, actor_net: torch.nn.Module) -> dict[str, torch.Tensor]:
    """What the bidder needs to act: the actor and the state normaliser."""
    out = {f"actor.{k}": v.detach().clone().contiguous() for k, v in actor_net.state_dict().items()}
    out.update({f"norm.{k}": v.detach().clone().contiguous() for k, v in norm.state_dict().items()})
    return out


def learner_policy_tensors(learner: SupervisedAC | ResidualLearner) -> dict[str, torch.Tensor]:
    """What a bidder needs of ``learner`` to act (the supervised_ac actor and normaliser;
    the residual learner's actor), copied."""
    return {k: v.detach().clone().contiguous() for k, v in _policy_tensor_views(learner).items()}


def _policy_tensor_views(learner: SupervisedAC | ResidualLearner) -> dict[str, torch.Tensor]:
    """:func:`learner_policy_tensors` without the copies (to be read at once)."""
    out = {f"actor.{k}": v for k, v in learner.actor_net.state_dict().items()}
    if not _is_residual(learner):
        out.update({f"norm.{k}": v for k, v in learner.norm.state_dict().items()})
    return out


def _is_residual(learner: object) -> bool:
    # (not an import of trainer.residual: that would load torchrl into the paper's trainer)
    from trainer.supervised_ac import SupervisedAC

    return not isinstance(learner, SupervisedAC)


class _Template:
    """A learner's safetensors payload, laid out once by safetensors itself (header and
    offsets depend only on names, shapes and dtypes), then refilled in place with the
    tensors' current bytes: the same bytes as ``safetensors.torch.save`` (tested), in a
    tenth of its time (it was most of a publication's cost, once per update)."""

    def __init__(self, tensors: dict[str, torch.Tensor]):
        self.blob = bytearray(st_save(tensors))
        (header_len,) = struct.unpack("<Q", self.blob[:8])
        header = json.loads(self.blob[8:8 + header_len])
        start = 8 + header_len
        self.layout = {name: (tuple(tensors[name].shape), tensors[name].dtype,
                              start + info["data_offsets"][0], start + info["data_offsets"][1])
                       for name, info in header.items() if name != "__metadata__"}

    def fill(self, tensors: dict[str, torch.Tensor]) -> bytes | None:
        """The payload of ``tensors``, or None if their names, shapes or dtypes changed."""
        if tensors.keys() != self.layout.keys():
            return None
        for name, t in tensors.items():
            shape, dtype, begin, end = self.layout[name]
            if tuple(t.shape) != shape or t.dtype != dtype:
                return None
            self.blob[begin:end] = t.detach().contiguous().numpy().tobytes()
        return bytes(self.blob)


_TEMPLATES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""Each learner's template (dropped with the learner)."""


def policy_blob(learner: SupervisedAC | ResidualLearner) -> bytes:
    """The safetensors bytes of what a bidder needs of ``learner`` (as
    ``safetensors.torch.save(learner_policy_tensors(learner))``)."""
    tensors = _policy_tensor_views(learner)
    template = _TEMPLATES.get(learner)
    blob = template.fill(tensors) if template is not None else None
    if blob is None:
        template = _TEMPLATES[learner] = _Template(learner_policy_tensors(learner))
        blob = bytes(template.blob)
    return blob


def encode_weights(learner: SupervisedAC | ResidualLearner, agent_id: str,
                   epoch: str, sharing_agents: int = 1) -> PolicyWeights:
    blob = policy_blob(learner)
    return PolicyWeights(agent_id=agent_id, version=learner.version, epoch=epoch,
                         safetensors=blob, sharing_agents=sharing_agents,
                         sha256=weights_digest(agent_id, learner.version, epoch,
                                               sharing_agents, blob))
