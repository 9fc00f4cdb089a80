"""The bidder's copy of the policy: weights from the wire, validated, kept, acted on.

A payload anyone on the network can publish must not be able to run code, so weights
are never pickled: safetensors holds named tensors and nothing else. The checksum
(:func:`weights_digest`) covers the agent, the version, the epoch and the number of
agents sharing the policy as well as the bytes, so a genuine payload replayed with
another version is refused. (A SHA-256 is not a signature: a peer that computes its own
is kept out by the access-control router, which lets only the trainer publish weights.)
:class:`PolicyHolder` accepts a payload only if its checksum matches, it parses, it has
exactly the expected tensor names, shapes and dtypes, every value is finite, it is for
this agent, and its version is newer than the one held. Anything else raises
:class:`WeightsError` with the reason, and the last good weights stay.

Every check is numpy's and the weights are kept as numpy arrays: torch is imported, and
the actor built, only when the bidder must run the actor itself (a strict paper bidder
acts on its trainer's actions and never does). ``import torch`` is about 250 MB of a
process's memory, more than half a learned bidder's.
"""

from __future__ import annotations

import hashlib
import json
import logging
from typing import TYPE_CHECKING, Any

import numpy as np
from safetensors import SafetensorError, deserialize
from safetensors.numpy import save as np_save

from foundation.config import ResidualConfig, SupervisedACConfig
from gateway.messages import PolicyWeights
from trainer.spec import policy_spec

if TYPE_CHECKING:
    import torch

__all__ = ["PolicyHolder", "WeightsError", "weights_digest"]

log = logging.getLogger(__name__)

_DTYPES = {"F32": np.dtype(np.float32), "F64": np.dtype(np.float64)}
"""safetensors' names of the dtypes a policy has."""


class WeightsError(ValueError):
    """A weights payload that was refused; ``kind`` names the reason."""

    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind


def weights_digest(agent_id: str, version: int, epoch: str, sharing_agents: int,
                   blob: bytes) -> str:
    """The SHA-256 a :class:`PolicyWeights` carries: of its header and its bytes."""
    h = hashlib.sha256(f"{agent_id}\n{version}\n{epoch}\n{sharing_agents}\n".encode())
    h.update(blob)
    return h.hexdigest()


class _Layout:
    """Where each tensor of a policy payload lies, for the payloads whose header is
    byte for byte the one safetensors writes for these names, shapes and dtypes."""

    def __init__(self, spec: dict[str, tuple[tuple[int, ...], np.dtype]]):
        blob = np_save({k: np.zeros(shape, dtype) for k, (shape, dtype) in spec.items()})
        header_len = int.from_bytes(blob[:8], "little")
        self.header = blob[:8 + header_len]
        self.size = len(blob)
        start = 8 + header_len
        info = json.loads(blob[8:8 + header_len])
        self.tensors: list[tuple[int, int, str, np.dtype, tuple[int, ...]]] = sorted(
            (start + i["data_offsets"][0], start + i["data_offsets"][1], name,
             spec[name][1], spec[name][0])
            for name, i in info.items() if name != "__metadata__")
        # The runs of one dtype, each checked for NaN and infinity in one numpy call.
        self.runs: list[tuple[int, int, np.dtype]] = []
        for begin, end, _, dtype, _ in self.tensors:
            if self.runs and self.runs[-1][2] == dtype and self.runs[-1][1] == begin:
                self.runs[-1] = (self.runs[-1][0], end, dtype)
            else:
                self.runs.append((begin, end, dtype))

    def matches(self, blob: bytes) -> bool:
        return len(blob) == self.size and blob.startswith(self.header)

    def finite(self, blob: bytes) -> bool:
        return all(bool(np.isfinite(np.frombuffer(blob, dtype=dt, count=(end - begin)
                                                  // dt.itemsize, offset=begin)).all())
                   for begin, end, dt in self.runs)

    def arrays(self, blob: bytes) -> dict[str, np.ndarray]:
        """Read-only views of ``blob``'s tensors (no copy)."""
        return {name: np.frombuffer(blob, dtype=dtype, offset=begin,
                                    count=(end - begin) // dtype.itemsize).reshape(shape)
                for begin, end, name, dtype, shape in self.tensors}


class PolicyHolder:
    """The bidder's copy of the policy (no optimiser, no critic); version 0 = none yet.
    ``config`` says whose: the paper's learner (``SupervisedACConfig``) or the residual
    learner (``ResidualConfig``)."""

    def __init__(self, config: SupervisedACConfig | ResidualConfig, agent_id: str):
        self.config = config
        self.agent_id = agent_id
        self.residual = isinstance(config, ResidualConfig)
        self._spec = policy_spec(config)
        self._layout = _Layout(self._spec)
        self._arrays: dict[str, np.ndarray] | None = None
        """The last good weights (views of their payload), None before the first."""
        self._torch: tuple[Any, Any, dict[str, Any]] | None = None
        """(normaliser, actor, their tensors by name), built on the first act on weights."""
        self._in_torch = -1
        """The version the torch modules hold."""
        self.version = 0
        self.has_weights = False

    # ------------------------------------------------------------------ acting
    def _modules(self) -> tuple[Any, Any]:
        """The torch normaliser (None for the residual learner) and actor, holding the
        current weights (copied in only when they changed)."""
        if self._torch is None:
            # (a strict paper bidder gets here only when an action did not come: worth a
            # line, as the import costs about a second once)
            log.info("loading torch to run the actor on the weights (version %d)", self.version)
            from trainer.networks import OBS_DIM, RunningNorm, actor_network, residual_actor

            if self.residual:
                norm, net = None, residual_actor(self.config)  # type: ignore[arg-type]
            else:
                norm = RunningNorm(OBS_DIM, clip=self.config.normaliser_clip)  # type: ignore[union-attr]
                net = actor_network(self.config)  # type: ignore[arg-type]
            # Where each named tensor goes: the modules' own parameters and buffers
            # (state_dict shares their storage).
            slots = {f"actor.{k}": v for k, v in net.state_dict().items()}
            if norm is not None:
                slots.update({f"norm.{k}": v for k, v in norm.state_dict().items()})
            self._torch = (norm, net, slots)
        norm, net, slots = self._torch
        if self._arrays is not None and self._in_torch != self.version:
            for name, arr in self._arrays.items():
                np.copyto(slots[name].numpy(), arr)
            self._in_torch = self.version
        return norm, net

    def warm(self) -> None:
        """Load torch and build the actor now (a bidder that will run it: its first act
        then costs no import)."""
        self._modules()

    @property
    def norm(self):
        return self._modules()[0]

    @property
    def actor_net(self):
        return self._modules()[1]

    def actor_mean(self, observation: np.ndarray | torch.Tensor) -> torch.Tensor:
        """The actor's mean for one raw observation (float32), as the learner computes it."""
        import torch

        from trainer.networks import actor_mean

        norm, net = self._modules()
        obs = torch.as_tensor(observation)
        with torch.no_grad():
            if self.residual:  # the same call as ResidualLearner.actor_mean
                return net(obs.reshape(1, -1).float())[0]
            return actor_mean(norm, net, obs)

    # ------------------------------------------------------------------ loading
    def load(self, msg: PolicyWeights) -> None:
        """Swap in ``msg``'s weights, or raise :class:`WeightsError` and keep the old."""
        if msg.agent_id != self.agent_id:
            raise WeightsError("wrong_agent", f"weights for {msg.agent_id!r}, "
                                              f"this bidder is {self.agent_id!r}")
        if self.has_weights and msg.version <= self.version:
            raise WeightsError("stale", f"version {msg.version} is not newer than "
                                        f"{self.version}")
        blob = msg.safetensors
        if weights_digest(msg.agent_id, msg.version, msg.epoch, msg.sharing_agents,
                          blob) != msg.sha256:
            raise WeightsError("checksum", "the SHA-256 of the header and payload does not "
                                           "match (altered, or replayed with another version)")
        if self._layout.matches(blob) and self._layout.finite(blob):
            # The payload is laid out exactly as this holder's own would be (header byte for
            # byte, total length): names, shapes and dtypes are right, and the tensors are
            # read in place (a trainer's payloads always take this path, tested). A NaN:
            # the general path below names the tensor and raises.
            arrays = self._layout.arrays(blob)
        else:
            arrays = self._checked(blob)
        self._arrays = arrays
        self.version = msg.version
        self.has_weights = True

    def _checked(self, blob: bytes) -> dict[str, np.ndarray]:
        """Any other payload: parsed by safetensors, every tensor checked by name."""
        try:
            parsed = deserialize(blob)
        except (SafetensorError, ValueError) as exc:
            raise WeightsError("unreadable", f"not a safetensors payload: {exc}") from exc
        got = {name: info for name, info in parsed}
        if set(got) != set(self._spec):
            missing, extra = set(self._spec) - set(got), set(got) - set(self._spec)
            raise WeightsError("names", f"missing {sorted(missing)}, unexpected {sorted(extra)}")
        arrays = {}
        for name, info in got.items():
            shape, dtype = self._spec[name]
            if tuple(info["shape"]) != shape or _DTYPES.get(info["dtype"]) != dtype:
                raise WeightsError("shape", f"{name}: {tuple(info['shape'])} {info['dtype']}, "
                                            f"expected {shape} {dtype}")
            arrays[name] = np.frombuffer(bytes(info["data"]), dtype=dtype).reshape(shape)
        bad = next((n for n, a in arrays.items() if not np.isfinite(a).all()), None)
        if bad is not None:
            raise WeightsError("non_finite", f"{bad} holds NaN or infinity")
        return arrays
