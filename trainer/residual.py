"""The residual learner (``residual_ac``), read top to bottom.

Its supervisor is the exact price-maker MPC on the stack it learns online
(``mpc_dp_learned``). The learner proposes a *correction* to that MPC's bid, a change of
its MW and of its offer price, and is judged, every interval, by what the correction
would have earned against the supervisor's own bid in the same market:

    advantage_t = [r(proposal) - r(supervisor)] + [V1(s_proposal) - V1(s_supervisor)]

r: the realised revenue of whichever bid went out and the market's counterfactual for
the other (the emulator clears it in shadow); V1: the supervisor's own value of the state
of energy each bid leads to (its plan's value function), so that energy kept or spent is
counted too. A correction the model already makes optimal has advantage <= 0: the
learner earns only where the market is not what the model says. (The bidder computes the
advantage, :mod:`bidder.residual`; it acts on the learner only while the advantage summed
over its recent evaluations is positive: the trust rule.)

Because the advantage already values the future through V1, learning it is a contextual
bandit: no bootstrapping, no target networks. Off-policy, from a torchrl replay buffer,
batched (TensorDict keys as the contract):

- critic  Q(observation, action) -> ``advantage``: regression on what each explored
  correction earned (MSE, Adam);
- actor   observation -> ``action`` in [-1, 1]^2 (tanh; x the largest correction): climbs
  the critic, maximise Q(o, actor(o)) (Adam, the critic held fixed).

Observation (9 features, every one scaled by the battery or the market, clipped to
[-5, 5], so nothing explodes at the start): time of day (sin, cos), state of energy /
capacity, the supervisor's MW / largest power, its predicted price, the no-battery
forecast price, the demand / the first demand seen, and the price the model predicts
with the largest correction up and down (prices / ``price_scale_aud_per_mwh``).

One :meth:`ResidualLearner.learn` per transition: store it, then (once ``warmup``
transitions are in) ``updates_per_transition`` batched steps. Deterministic given
``seed``: the networks' initial weights and the buffer's sampling have their own
generator.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer

from foundation.config import ResidualConfig
from trainer.bounds import NonFiniteUpdate
from trainer.networks import RESIDUAL_ACT_DIM as ACT_DIM
from trainer.networks import RESIDUAL_OBS_DIM as OBS_DIM
from trainer.networks import mlp, residual_actor

__all__ = ["ACT_DIM", "OBS_DIM", "ResidualLearner", "ResidualStats", "residual_actor"]

log = logging.getLogger(__name__)

# torchrl announces every storage it initialises at INFO: not news for our users.
logging.getLogger("torchrl").setLevel(logging.WARNING)

class _Critic(nn.Module):
    def __init__(self, config: ResidualConfig):
        super().__init__()
        self.net = mlp(OBS_DIM + ACT_DIM, config.hidden, 1, "relu")

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], dim=-1))


@dataclass(frozen=True)
class ResidualStats:
    """What one :meth:`ResidualLearner.learn` did (the training metrics)."""

    advantage: float
    """The transition's advantage, as given (AUD x reward scale)."""
    critic_loss: float | None
    """Mean squared error of the critic on the batch (None before the warm-up ends)."""
    actor_loss: float | None
    """-Q(o, actor(o)) on the batch."""
    buffer: int


class ResidualLearner:
    """Actor, critic, replay buffer and their updates."""

    def __init__(self, config: ResidualConfig, seed: int = 0):
        self.config = config
        torch.manual_seed(seed)  # the one seeding point of the initial weights
        self.actor_net = residual_actor(config)
        self.critic_net = _Critic(config)
        self.actor = TensorDictModule(self.actor_net, in_keys=["observation"],
                                      out_keys=["action"])
        self.critic = TensorDictModule(self.critic_net, in_keys=["observation", "action"],
                                       out_keys=["advantage"])
        self.generator = torch.Generator().manual_seed(seed)
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(config.buffer_size),
                                   batch_size=config.batch_size, generator=self.generator)
        self.opt_actor = torch.optim.Adam(self.actor_net.parameters(), lr=config.actor_lr)
        self.opt_critic = torch.optim.Adam(self.critic_net.parameters(), lr=config.critic_lr)
        self.version = 0
        """Transitions learned from: the policy version."""
        self.refused: Counter[str] = Counter()
        """Updates undone because they would have made a weight non-finite."""

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def actor_mean(self, observation: torch.Tensor) -> torch.Tensor:
        """The proposed correction (in [-1, 1]^2) for one observation."""
        return self.actor_net(observation.reshape(1, OBS_DIM).float())[0]

    # ------------------------------------------------------------------ learning
    def learn(self, observation, action, advantage: float) -> ResidualStats:
        """Store one evaluated correction, then the batched updates."""
        f32 = torch.float32
        row = TensorDict({
            "observation": torch.tensor([observation], dtype=f32),
            "action": torch.tensor([action], dtype=f32),
            "advantage": torch.tensor([[advantage]], dtype=f32),
        }, batch_size=[1])
        if not all(bool(torch.isfinite(v).all()) for v in row.values()):
            # (stored, it would be sampled again and again: one number poisons for good)
            raise NonFiniteUpdate("a non-finite input (in float32): not stored, nothing learned")
        self.buffer.extend(row)
        self.version += 1
        critic_loss = actor_loss = None
        if len(self.buffer) >= self.config.warmup:
            before = self._snapshot()
            for _ in range(self.config.updates_per_transition):
                batch = self.buffer.sample()
                critic_loss = self.critic_step(batch)
                actor_loss = self.actor_step(batch)
            if not all(bool(torch.isfinite(p).all()) for p in (
                    *self.actor_net.parameters(), *self.critic_net.parameters())):
                self._restore(before)
                self.refused["update"] += 1
                log.warning("version %d: the update would make a weight non-finite: undone, "
                            "the last good weights kept", self.version)
                critic_loss = actor_loss = None
        return ResidualStats(advantage=float(advantage), critic_loss=critic_loss,
                             actor_loss=actor_loss, buffer=len(self.buffer))

    def _snapshot(self) -> tuple[list[torch.Tensor], list[dict]]:
        """The weights and both optimisers' state, cloned tensor by tensor (a deepcopy of
        the state dicts cost a third of an update)."""
        params = [p.detach().clone() for p in (*self.actor_net.parameters(),
                                                *self.critic_net.parameters())]
        states = [{p: {k: v.clone() if torch.is_tensor(v) else v for k, v in st.items()}
                   for p, st in opt.state.items()} for opt in (self.opt_actor, self.opt_critic)]
        return params, states

    @torch.no_grad()
    def _restore(self, snapshot: tuple[list[torch.Tensor], list[dict]]) -> None:
        params, states = snapshot
        for p, saved in zip((*self.actor_net.parameters(), *self.critic_net.parameters()),
                            params, strict=True):
            p.copy_(saved)
        for opt, saved in zip((self.opt_actor, self.opt_critic), states, strict=True):
            opt.state.clear()
            opt.state.update(saved)

    def critic_step(self, batch: TensorDict) -> float:
        """Q(o, a) towards the advantage a earned (MSE)."""
        self.opt_critic.zero_grad(set_to_none=True)
        q = self.critic(batch.select("observation", "action").clone())["advantage"]
        loss = (q - batch["advantage"]).pow(2).mean()
        loss.backward()
        self.opt_critic.step()
        return float(loss.detach())

    def actor_step(self, batch: TensorDict) -> float:
        """The actor up the critic: minimise -Q(o, actor(o)) (only the actor moves)."""
        self.opt_actor.zero_grad(set_to_none=True)
        proposal = self.actor(batch.select("observation").clone())
        q = self.critic_net(proposal["observation"], proposal["action"])
        loss = -q.mean()
        loss.backward()
        self.critic_net.zero_grad(set_to_none=True)  # the critic is not moved by this step
        self.opt_actor.step()
        return float(loss.detach())

    # ------------------------------------------------------------------ state
    def buffer_tensors(self) -> dict[str, torch.Tensor]:
        """The replay buffer's content and the sampler's generator (for checkpoints)."""
        n = len(self.buffer)
        data = self.buffer[:n] if n else None  # storage order (the writer's cursor below)
        out = {"rng": self.generator.get_state(),
               "cursor": torch.tensor(int(getattr(self.buffer._writer, "_cursor", n)))}
        if data is not None:
            out.update({f"data.{k}": data[k].contiguous() for k in
                        ("observation", "action", "advantage")})
        return out

    def load_buffer_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        self.buffer.empty()
        if "data.observation" in tensors:
            self.buffer.extend(TensorDict({
                k: tensors[f"data.{k}"] for k in ("observation", "action", "advantage")},
                batch_size=[tensors["data.observation"].shape[0]]))
        self.buffer._writer._cursor = int(tensors["cursor"])
        self.generator.set_state(tensors["rng"])


