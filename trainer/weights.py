"""Policy weights on the wire: safetensors bytes with a SHA-256, validated before use.

A payload anyone on the network can publish must not be able to run code, so weights
are never pickled: safetensors holds named tensors and nothing else. The checksum
(:func:`weights_digest`) covers the agent, the version, the epoch and the number of
agents sharing the policy as well as the bytes, so a genuine payload replayed with
another version is refused. (A SHA-256 is not a signature: a peer that computes its own
is kept out by the access-control router, which lets only the trainer publish weights.)
The bidder's :class:`PolicyHolder` accepts a payload only if its checksum matches, it parses, it has
exactly the expected tensor names, shapes and dtypes, every value is finite, it is for
this agent, and its version is newer than the one held. Anything else raises
:class:`WeightsError` with the reason, and the last good weights stay.
"""

from __future__ import annotations

import hashlib
import json
import struct
import weakref
from typing import TYPE_CHECKING

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from foundation.config import ResidualConfig, SupervisedACConfig
from gateway.messages import PolicyWeights
from trainer.networks import OBS_DIM, RunningNorm, actor_mean, actor_network, residual_actor

if TYPE_CHECKING:  # the residual learner imports torchrl and tensordict, which a bidder
    from trainer.residual import ResidualLearner  # need not
    from trainer.supervised_ac import SupervisedAC

__all__ = ["PolicyHolder", "WeightsError", "encode_weights", "learner_policy_tensors",
           "policy_tensors", "weights_digest"]


class WeightsError(ValueError):
    """A weights payload that was refused; ``kind`` names the reason."""

    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind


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


def weights_digest(agent_id: str, version: int, epoch: str, sharing_agents: int,
                   blob: bytes) -> str:
    """The SHA-256 a :class:`PolicyWeights` carries: of its header and its bytes."""
    h = hashlib.sha256(f"{agent_id}\n{version}\n{epoch}\n{sharing_agents}\n".encode())
    h.update(blob)
    return h.hexdigest()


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


class _Layout:
    """Where each tensor of a policy payload lies, for the payloads whose header is
    byte for byte the one safetensors writes for these names, shapes and dtypes."""

    def __init__(self, spec: dict[str, tuple[tuple[int, ...], torch.dtype]]):
        blob = st_save({k: torch.zeros(shape, dtype=dtype) for k, (shape, dtype) in spec.items()})
        (header_len,) = struct.unpack("<Q", blob[:8])
        self.header = blob[:8 + header_len]
        self.size = len(blob)
        info = json.loads(blob[8:8 + header_len])
        start = 8 + header_len
        self.tensors = sorted(((start + i["data_offsets"][0], start + i["data_offsets"][1], name,
                                spec[name][1], spec[name][0])
                               for name, i in info.items() if name != "__metadata__"))
        # The runs of one dtype, each checked for NaN and infinity in one numpy call.
        self.runs: list[tuple[int, int, np.dtype]] = []
        for begin, end, _, dtype, _ in self.tensors:
            np_dtype = torch.empty((), dtype=dtype).numpy().dtype
            if self.runs and self.runs[-1][2] == np_dtype and self.runs[-1][1] == begin:
                self.runs[-1] = (self.runs[-1][0], end, np_dtype)
            else:
                self.runs.append((begin, end, np_dtype))

    def matches(self, blob: bytes) -> bool:
        return len(blob) == self.size and blob.startswith(self.header)

    def finite(self, blob: bytes) -> bool:
        return all(bool(np.isfinite(np.frombuffer(blob, dtype=dt, count=(end - begin)
                                                  // dt.itemsize, offset=begin)).all())
                   for begin, end, dt in self.runs)

    def copy_into(self, blob: bytes, slots: dict[str, torch.Tensor]) -> None:
        data = bytearray(blob)  # writable, so that torch may view it without a warning
        with torch.no_grad():
            for begin, end, name, dtype, shape in self.tensors:
                if end > begin:
                    slots[name].copy_(torch.frombuffer(data, dtype=dtype, offset=begin,
                                                       count=slots[name].numel()).view(shape))


class PolicyHolder:
    """The bidder's copy of the policy (no optimiser, no critic); version 0 = none yet.
    ``config`` says whose: the paper's learner (``SupervisedACConfig``) or the residual
    learner (``ResidualConfig``)."""

    def __init__(self, config: SupervisedACConfig | ResidualConfig, agent_id: str):
        self.config = config
        self.agent_id = agent_id
        self.residual = isinstance(config, ResidualConfig)
        if self.residual:
            self.norm = None
            self.actor_net = residual_actor(config)  # type: ignore[arg-type]
            spec = {f"actor.{k}": v for k, v in self.actor_net.state_dict().items()}
        else:
            self.norm = RunningNorm(OBS_DIM, clip=config.normaliser_clip)  # type: ignore[union-attr]
            self.actor_net = actor_network(config)  # type: ignore[arg-type]
            spec = policy_tensors(self.norm, self.actor_net)
        self._spec = {k: (tuple(v.shape), v.dtype) for k, v in spec.items()}
        # Where each named tensor goes: the module's own parameters and buffers (state_dict
        # shares their storage), written in place once a payload has passed every check.
        self._slots = {f"actor.{k}": v for k, v in self.actor_net.state_dict().items()}
        if self.norm is not None:
            self._slots.update({f"norm.{k}": v for k, v in self.norm.state_dict().items()})
        self.version = 0
        self.has_weights = False
        self._layout = _Layout(self._spec)

    @torch.no_grad()
    def actor_mean(self, observation: torch.Tensor) -> torch.Tensor:
        if self.residual:  # the same call as ResidualLearner.actor_mean
            return self.actor_net(observation.reshape(1, -1).float())[0]
        return actor_mean(self.norm, self.actor_net, observation)

    def load(self, msg: PolicyWeights) -> None:
        """Swap in ``msg``'s weights, or raise :class:`WeightsError` and keep the old."""
        if msg.agent_id != self.agent_id:
            raise WeightsError("wrong_agent", f"weights for {msg.agent_id!r}, "
                                              f"this bidder is {self.agent_id!r}")
        if self.has_weights and msg.version <= self.version:
            raise WeightsError("stale", f"version {msg.version} is not newer than "
                                        f"{self.version}")
        if weights_digest(msg.agent_id, msg.version, msg.epoch, msg.sharing_agents,
                          msg.safetensors) != msg.sha256:
            raise WeightsError("checksum", "the SHA-256 of the header and payload does not "
                                           "match (altered, or replayed with another version)")
        if self._layout.matches(msg.safetensors):
            # The payload is laid out exactly as this holder's own would be (header byte for
            # byte, total length): names, shapes and dtypes are right, and the tensors are
            # read in place instead of being built by safetensors (a load in 0.17 ms
            # instead of 0.42, measured; a trainer's payloads always take this path, tested).
            if self._layout.finite(msg.safetensors):
                self._layout.copy_into(msg.safetensors, self._slots)
                self.version = msg.version
                self.has_weights = True
                return
            # (a NaN: the general path below names the tensor and raises)
        try:
            tensors = st_load(msg.safetensors)
        except (SafetensorError, ValueError) as exc:
            raise WeightsError("unreadable", f"not a safetensors payload: {exc}") from exc
        if set(tensors) != set(self._spec):
            missing, extra = set(self._spec) - set(tensors), set(tensors) - set(self._spec)
            raise WeightsError("names", f"missing {sorted(missing)}, unexpected {sorted(extra)}")
        for name, t in tensors.items():
            shape, dtype = self._spec[name]
            if tuple(t.shape) != shape or t.dtype != dtype:
                raise WeightsError("shape", f"{name}: {tuple(t.shape)} {t.dtype}, "
                                            f"expected {shape} {dtype}")
        # One finiteness check per dtype over every tensor (each on its own cost more
        # than the rest of the load); only then is anything written.
        by_dtype: dict[torch.dtype, list[torch.Tensor]] = {}
        for t in tensors.values():
            by_dtype.setdefault(t.dtype, []).append(t.reshape(-1))
        if not all(bool(torch.isfinite(torch.cat(ts)).all()) for ts in by_dtype.values()):
            bad = next(n for n, t in tensors.items() if not torch.isfinite(t).all())
            raise WeightsError("non_finite", f"{bad} holds NaN or infinity")
        with torch.no_grad():
            for name, t in tensors.items():
                self._slots[name].copy_(t)
        self.version = msg.version
        self.has_weights = True
