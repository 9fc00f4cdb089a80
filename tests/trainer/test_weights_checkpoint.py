"""Weights payloads are validated before use; checkpoints resume a learner exactly."""

from __future__ import annotations

import msgspec
import pytest
import torch
from safetensors.torch import save as st_save

from foundation.config import ResidualConfig, SupervisedACConfig
from gateway.messages import PolicyWeights, decode, encode
from tests.trainer.test_supervised_ac import transition
from trainer.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from trainer.supervised_ac import SupervisedAC
from trainer.weights import (
    PolicyHolder,
    WeightsError,
    encode_weights,
    policy_tensors,
    weights_digest,
)

CFG = SupervisedACConfig()
OBS = torch.tensor([70.0, 60.0, 500.0, 3.0, 1300.0], dtype=torch.float64)


def learner(version: int = 5) -> SupervisedAC:
    ac = SupervisedAC(CFG, seed=1)
    for _ in range(version):
        ac.learn(transition(1.0))
    return ac


def signed(blob: bytes, version: int, agent: str = "battery") -> PolicyWeights:
    return PolicyWeights(agent_id=agent, version=version, epoch="e", safetensors=blob,
                         sha256=weights_digest(agent, version, "e", 1, blob))


def test_good_weights_cross_the_wire_and_act_alike() -> None:
    ac = learner()
    msg = decode(encode(encode_weights(ac, "battery", "e")), PolicyWeights)
    holder = PolicyHolder(CFG, "battery")
    holder.load(msg)
    assert holder.version == 5 and holder.has_weights
    assert torch.equal(holder.actor_mean(OBS), ac.actor_mean(OBS))


@pytest.mark.parametrize("version", [6, 10**6, 10**8])
def test_a_genuine_payload_replayed_with_another_version_is_refused(version) -> None:
    """The checksum covers the version: a real trainer's weights, replayed with a higher
    version (which would make every later real update look stale), fail it, and the
    bidder keeps acting on, and moving on from, the real ones."""
    ac = learner(5)
    genuine = encode_weights(ac, "battery", "e")
    holder = PolicyHolder(CFG, "battery")
    holder.load(genuine)
    replayed = msgspec.structs.replace(genuine, version=version)
    with pytest.raises(WeightsError) as exc:
        holder.load(decode(encode(replayed), PolicyWeights))
    assert exc.value.kind == "checksum" and holder.version == 5
    ac.learn(transition(1.0))
    holder.load(decode(encode(encode_weights(ac, "battery", "e")), PolicyWeights))
    assert holder.version == 6


def test_a_version_no_trainer_can_have_is_refused_on_the_wire() -> None:
    """A version beyond MAX_VERSION (more transitions than a century of intervals) is not
    a PolicyWeights at all."""
    from gateway.messages import MAX_VERSION, MessageError

    blob = st_save(policy_tensors(learner(0).norm, learner(0).actor_net))
    for version in (MAX_VERSION + 1, 10**30, -1):
        msg = encode(PolicyWeights(agent_id="battery", version=version, epoch="e",
                                   safetensors=blob,
                                   sha256=weights_digest("battery", version, "e", 1, blob)))
        with pytest.raises(MessageError, match="version"):
            decode(msg, PolicyWeights)


def _tampered(kind: str) -> PolicyWeights:
    ac = learner()
    tensors = policy_tensors(ac.norm, ac.actor_net)
    if kind == "non_finite":
        tensors["actor.0.weight"][0, 0] = float("nan")
    elif kind == "shape":
        tensors["actor.0.weight"] = torch.zeros(3, 3)
    elif kind == "names":
        tensors["actor.extra"] = torch.zeros(1)
    elif kind == "dtype":
        tensors["actor.0.bias"] = tensors["actor.0.bias"].double()
    elif kind == "dtype_numpy_lacks":
        tensors["actor.0.bias"] = tensors["actor.0.bias"].bfloat16()
    msg = signed(st_save(tensors), version=99)
    if kind == "checksum":
        msg = msgspec.structs.replace(msg, sha256="0" * 64)
    if kind == "unreadable":
        msg = signed(b"\x80\x04 definitely not safetensors (a pickle, say)", version=99)
    if kind == "wrong_agent":
        msg = msgspec.structs.replace(msg, agent_id="other")
    return msg


@pytest.mark.parametrize("kind, reason", [
    ("non_finite", "non_finite"), ("shape", "shape"), ("names", "names"), ("dtype", "shape"),
    ("dtype_numpy_lacks", "shape"),
    ("checksum", "checksum"), ("unreadable", "unreadable"), ("wrong_agent", "wrong_agent"),
])
def test_bad_weights_are_refused_and_the_last_good_ones_stay(kind, reason) -> None:
    holder = PolicyHolder(CFG, "battery")
    holder.load(encode_weights(learner(), "battery", "e"))
    before = holder.actor_mean(OBS).clone()
    with pytest.raises(WeightsError) as exc:
        holder.load(_tampered(kind))
    assert exc.value.kind == reason
    assert holder.version == 5 and torch.equal(holder.actor_mean(OBS), before)


@pytest.mark.parametrize("where", ["actor.2.bias", "norm.m2", "norm.count"])
def test_a_non_finite_value_is_refused_wherever_it_lies(where) -> None:
    """A NaN or infinity in any tensor (float32 actor, float64 normaliser) of a payload laid
    out exactly as a genuine one, which the holder reads in place."""
    holder = PolicyHolder(CFG, "battery")
    holder.load(encode_weights(learner(), "battery", "e"))
    before = holder.actor_mean(OBS).clone()
    for bad in (float("nan"), float("inf"), -float("inf")):
        ac = learner()
        tensors = policy_tensors(ac.norm, ac.actor_net)
        tensors[where].reshape(-1)[-1] = bad
        msg = signed(st_save(tensors), version=99)
        assert holder._layout.matches(msg.safetensors)
        with pytest.raises(WeightsError, match=where.replace(".", r"\.")) as exc:
            holder.load(msg)
        assert exc.value.kind == "non_finite"
        assert holder.version == 5 and torch.equal(holder.actor_mean(OBS), before)


def test_a_payload_with_bytes_after_its_tensors_is_read_by_safetensors() -> None:
    """Only a payload of exactly the expected length is read in place; any other goes to
    safetensors' own checks (which refuse trailing bytes)."""
    holder = PolicyHolder(CFG, "battery")
    ac = learner()
    blob = st_save(policy_tensors(ac.norm, ac.actor_net)) + b"\0" * 8
    assert not holder._layout.matches(blob)
    with pytest.raises(WeightsError) as exc:
        holder.load(signed(blob, version=5))
    assert exc.value.kind == "unreadable" and holder.version == 0


def test_stale_weights_are_refused() -> None:
    holder = PolicyHolder(CFG, "battery")
    holder.load(encode_weights(learner(5), "battery", "e"))
    with pytest.raises(WeightsError) as exc:
        holder.load(encode_weights(learner(3), "battery", "e"))
    assert exc.value.kind == "stale" and holder.version == 5


def test_a_resumed_learner_continues_exactly(tmp_path) -> None:
    straight = learner(6)
    first = learner(3)
    save_checkpoint(tmp_path / "c.ckpt", first, {("e", 0), ("e", 1), ("e", 2)})
    resumed = SupervisedAC(CFG, seed=99)  # other initial weights: all must come from the file
    assert load_checkpoint(tmp_path / "c.ckpt", resumed) == {("e", 0), ("e", 1), ("e", 2)}
    assert resumed.version == 3
    for _ in range(3):
        resumed.learn(transition(1.0))
    for a, b in zip(list(straight.actor_net.parameters()) + list(straight.critic_net.parameters()),
                    list(resumed.actor_net.parameters()) + list(resumed.critic_net.parameters()),
                    strict=True):
        assert torch.equal(a, b)


def test_checkpoint_of_another_config_is_refused(tmp_path) -> None:
    save_checkpoint(tmp_path / "c.ckpt", learner(1), set())
    other = SupervisedAC(msgspec.structs.replace(CFG, critic_lr=0.5))
    with pytest.raises(CheckpointError, match="another learner config"):
        load_checkpoint(tmp_path / "c.ckpt", other)
    (tmp_path / "bad.ckpt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(tmp_path / "bad.ckpt", other)


@pytest.mark.parametrize("kind", ["supervised_ac", "residual_ac"])
def test_published_bytes_are_safetensors_own_after_every_update(kind) -> None:
    """The payload is refilled in place each update: it must stay what safetensors itself
    writes for the tensors of the moment, and load in the bidder to those tensors."""
    from foundation.config import ResidualConfig
    from trainer.residual import ResidualLearner
    from trainer.weights import learner_policy_tensors, policy_blob

    if kind == "residual_ac":
        lrn = ResidualLearner(ResidualConfig(batch_size=4, warmup=2), seed=2)
        step = lambda: lrn.learn([0.1] * 9, [0.2, -0.3], 1.5)  # noqa: E731
        holder = PolicyHolder(ResidualConfig(batch_size=4, warmup=2), "battery")
    else:
        lrn = SupervisedAC(CFG, seed=2)
        step = lambda: lrn.learn(transition(1.0))  # noqa: E731
        holder = PolicyHolder(CFG, "battery")
    for _ in range(6):
        blob = policy_blob(lrn)
        assert blob == st_save(learner_policy_tensors(lrn))
        step()
    msg = encode_weights(lrn, "battery", "e")
    assert holder._layout.matches(msg.safetensors)  # the in-place read, not safetensors'
    holder.load(msg)
    want = learner_policy_tensors(lrn)
    got = {f"actor.{k}": v for k, v in holder.actor_net.state_dict().items()}
    if holder.norm is not None:
        got.update({f"norm.{k}": v for k, v in holder.norm.state_dict().items()})
    assert want.keys() == got.keys() and all(torch.equal(want[k], got[k]) for k in want)


def _python(code: str) -> str:
    """What ``code`` prints in a fresh interpreter (which modules it imports is the point)."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout


@pytest.mark.parametrize("config", [CFG, SupervisedACConfig(actor_hidden=(7, 3, 5)),
                                    ResidualConfig(), ResidualConfig(hidden=(4,))])
def test_the_torch_free_spec_is_the_networks_own(config) -> None:
    """The names, shapes and dtypes a bidder checks payloads against, computed without
    torch, are those of the torch modules the learners publish."""
    from trainer.networks import RunningNorm, actor_network, residual_actor
    from trainer.spec import policy_spec

    if isinstance(config, ResidualConfig):
        tensors = {f"actor.{k}": v for k, v in residual_actor(config).state_dict().items()}
    else:
        tensors = policy_tensors(RunningNorm(5), actor_network(config))
    assert policy_spec(config) == {k: (tuple(v.shape), v.numpy().dtype)
                                   for k, v in tensors.items()}


def test_a_paper_bidder_loads_weights_without_torch(tmp_path) -> None:
    """A strict paper bidder acts on its trainer's actions: its modules, its noise and its
    holder's checks and loads need no torch (about 250 MB of the process); the holder
    loads it only to run the actor itself."""
    (tmp_path / "w").write_bytes(encode(encode_weights(learner(), "battery", "e")))
    code = ("import sys, pathlib, bidder.service, bidder.learned, bidder.registry; "
            "from gateway.messages import decode, PolicyWeights; "
            "from foundation.config import load_config; "
            "from trainer.holder import PolicyHolder; "
            "cfg = load_config('configs/paper.yaml'); "
            "h = PolicyHolder(cfg.supervised_ac, 'battery'); "
            f"h.load(decode(pathlib.Path({str(tmp_path / 'w')!r}).read_bytes(), PolicyWeights)); "
            "bidder.registry.make_controller('supervised_ac', cfg, policy=h, sink=print)"
            "._exploration(3); "
            "print('torch' in sys.modules, h.version); "
            "h.actor_mean(__import__('numpy').zeros(5)); print('torch' in sys.modules)")
    out = _python(code).split()
    assert out == ["False", "5", "True"]


def test_a_bidder_acts_on_weights_without_torchrl_or_tensordict() -> None:
    """The bidder's side of the policy (holder, networks) imports neither: a learned
    bidder's process stays about a third smaller."""
    code = ("import sys, bidder.service, bidder.learned, bidder.residual, trainer.weights; "
            "from trainer.weights import PolicyHolder; "
            "from foundation.config import SupervisedACConfig, ResidualConfig; "
            "PolicyHolder(SupervisedACConfig(), 'a'); PolicyHolder(ResidualConfig(), 'a'); "
            "print(sorted(m for m in ('torchrl', 'tensordict') if m in sys.modules))")
    out = _python(code).strip()
    assert out == "[]"


def test_the_paper_learners_trainer_needs_neither_torchrl_nor_tensordict(tmp_path) -> None:
    """Learning, publishing and checkpointing the paper's learner: plain torch (the
    residual learner's replay buffer is torchrl's, and loads it when used)."""
    code = ("import sys, trainer.service; "
            "from trainer.learners import make_learner, learn; "
            "from trainer.weights import encode_weights; "
            "from trainer.checkpoint import save_checkpoint; "
            "from foundation.config import load_config; "
            "import torch; S = torch.tensor([[72.0, 61.0, 300.0, 14.0, 1250.0]]); "
            "l = make_learner('supervised_ac', load_config('configs/paper.yaml')); "
            "l.learn_tensors(S, S[:, :2], S[:, :2], S, S[:, :1], S[:, :1] > 0); "
            "encode_weights(l, 'battery', 'e'); "
            f"save_checkpoint(__import__('pathlib').Path({str(tmp_path / 'c.ckpt')!r}), l, set()); "
            "print(sorted(m for m in ('torchrl', 'tensordict') if m in sys.modules))")
    out = _python(code).strip()
    assert out == "[]"
