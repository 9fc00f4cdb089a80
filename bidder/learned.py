"""The learned bidder: the MPC supervises an actor; the blend goes to the shield.

Each interval t:

    a_S = the MPC's bid (normalised: MW / power scale, $/MWh / price scale)
    a_A = the actor's mean for the state; a_E ~ N(0, sigma) (one seeded generator)
    a   = k (a_A + a_E) + (1 - k) a_S        (the paper's text and its authors' code)

computed in physical units so that k = 0 proposes exactly the supervisor's bid. The
shield then checks ``a``. The reward of t, known once t has cleared, is the realised
revenue (clearing price x dispatched MW x interval hours) minus the Lagrangian penalty
mu . (violations of the proposed bid before the shield), times ``reward_scale``.

:class:`SupervisedACController` learns in the same process (``pricemaker simulate
--controller supervised_ac``): the transition of t is completed with the state of t+1
and learned from before the bid of t+1 is made.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from bidder.controller import ControllerOutput, Learner, MPCController, Outcome
from bidder.shield import ShieldDecision, Violations
from foundation.config import BatteryConfig, MPCConfig, SupervisedACConfig
from gateway.messages import Bid, MarketState, Telemetry, Transition

__all__ = ["Policy", "RiskSchedule", "SupervisedACController", "TransitionSink", "await_policy",
           "exploration_noise", "observation", "penalty_aud"]

log = logging.getLogger(__name__)


def observation(state: MarketState, telemetry: Telemetry) -> np.ndarray:
    """The paper's state: [price forecast $/MWh, last clearing price $/MWh, state of
    energy MWh, step of day, demand forecast MW] (last price = the forecast before the
    first clearing)."""
    forecast = state.price_forecast_aud_per_mwh[0]
    last = state.last_clearing_price_aud_per_mwh
    return np.array([forecast, forecast if last is None else last, telemetry.soe_mwh,
                     state.step_of_day, state.demand_forecast_mw[0]], dtype=np.float64)


_MT = np.random.RandomState(0)
_MASK53 = (1 << 53) - 1


def exploration_noise(seed: int) -> np.ndarray:
    """Two standard normal draws, exactly ``torch.randn(2, dtype=torch.float64,
    generator=torch.Generator().manual_seed(seed))`` (tested bit for bit over many seeds),
    without torch: a bidder acting on its trainer's actions then never loads it (about
    250 MB of the process).

    torch's CPU generator is the Mersenne Twister seeded as NumPy's legacy ``RandomState``
    seeds it (the seed's low 32 bits), and for fewer than 16 doubles it draws serially:
    two uniforms of 53 bits, each from two 32-bit outputs (the first the high half), and
    Box-Muller, r = sqrt(-2 log1p(-u2)), theta = 2 pi u1, giving r cos(theta) and then
    the cached r sin(theta). ``math`` calls the C library's functions that torch's scalar
    code calls; the RandomState stream is frozen by NumPy's policy and torch is pinned."""
    _MT.seed(seed & 0xFFFFFFFF)
    a, b, c, d = _MT.randint(0, 1 << 32, size=4, dtype=np.uint64).tolist()
    u1 = ((a << 32 | b) & _MASK53) * 2.0 ** -53
    u2 = ((c << 32 | d) & _MASK53) * 2.0 ** -53
    r = math.sqrt(-2.0 * math.log1p(-u2))
    theta = 2.0 * math.pi * u1
    return np.array([r * math.cos(theta), r * math.sin(theta)])


def penalty_aud(v: Violations, cfg: SupervisedACConfig) -> float:
    """mu . Y: the penalty of a proposed bid's violations (AUD, >= 0)."""
    if v.non_finite:
        return cfg.penalty_non_finite_aud
    return (cfg.penalty_aud_per_mw * v.power_excess_mw
            + cfg.penalty_aud_per_mwh * (v.soe_below_min_mwh + v.soe_above_max_mwh)
            + cfg.penalty_aud_per_aud_per_mwh * v.price_excess_aud_per_mwh)


@dataclass
class RiskSchedule:
    """k over the run. ``paper``: 0 for the hold, then + step every ``every`` intervals
    up to the max. ``adaptive``: a step is taken only while the learner's realised revenue
    over the last ``every`` intervals beat the supervisor's counterfactual (its bid
    cleared alone at the no-battery price, the best the supervisor can claim)."""

    cfg: SupervisedACConfig
    k: float = 0.0
    _learner_aud: list[float] = field(default_factory=list)
    _supervisor_aud: list[float] = field(default_factory=list)

    def at(self, t: int) -> float:
        c = self.cfg
        if t < c.k_hold_intervals:
            return 0.0
        if c.k_schedule == "paper":
            steps = (t - c.k_hold_intervals) // c.k_every
            return min(c.k_max, steps * c.k_step)
        if (t - c.k_hold_intervals) % c.k_every == 0 and self._learner_aud:
            if sum(self._learner_aud[-c.k_every:]) > sum(self._supervisor_aud[-c.k_every:]):
                self.k = min(c.k_max, self.k + c.k_step)
        return self.k

    def record(self, learner_aud: float, supervisor_aud: float) -> None:
        self._learner_aud.append(learner_aud)
        self._supervisor_aud.append(supervisor_aud)


@dataclass
class _Pending:
    observation: np.ndarray
    supervisor_action: np.ndarray
    actor_action: np.ndarray
    interval_id: int
    epoch: str
    k: float
    policy_version: int
    outcome: dict | None = None


class Policy(Protocol):
    """What acting needs: the actor's mean and the version of the weights. A policy may
    also have ``ready(observation)``, called after the supervisor has planned and before
    the weights are used, with the observation about to be acted on: the bidder
    service's strict mode waits there for the weights that include the transition just
    sent (or the trainer's action for that observation), so the trainer learns while
    the supervisor plans."""

    version: int

    def actor_mean(self, observation: np.ndarray) -> ArrayLike:
        """The actor's mean (float32 values) for one raw observation (float64)."""
        ...


TransitionSink = Callable[[Transition], None]


def await_policy(policy: object, observation: np.ndarray | None = None) -> None:
    """The policy's ``ready(observation)``, if it has one (:class:`Policy`)."""
    ready = getattr(policy, "ready", None)
    if ready is not None:
        ready(observation)


@dataclass
class SupervisedACController(Learner):
    """Supervisor (the MPC), actor, blend; the transitions go to ``sink``.

    By default the learner lives in this object (``pricemaker simulate``): the policy is
    the learner and the sink is its :meth:`~trainer.supervised_ac.SupervisedAC.learn`.
    The bidder service passes its own ``policy`` (weights from the trainer) and ``sink``
    (publish, and in strict mode wait for the weights that include it)."""

    battery: BatteryConfig
    energy_hours: float
    mpc_config: MPCConfig
    config: SupervisedACConfig
    seed: int = 0
    agent_id: str = "battery"
    policy: Policy | None = None
    sink: TransitionSink | None = None
    name: str = "supervised_ac"
    supervisor: object | None = None
    """The supervisor (anything with ``supervise(state, telemetry) -> (bid, plan)``);
    None: the paper's price-taker MPC."""
    failures: int = 0
    frozen_k: float | None = None
    """Set by :meth:`freeze`: no exploration, no learning, this risk factor throughout."""
    _last_k: float = 0.0
    _k_out: float | None = None
    """The risk factor of the last decision (its bid's ``k``)."""
    updates: list = field(default_factory=list)
    """The training metrics of every in-process learning step (:func:`trainer.learners.learn`)."""

    def __post_init__(self) -> None:
        if self.supervisor is None:
            self.supervisor = MPCController(self.battery, self.energy_hours, self.mpc_config,
                                            agent_id=self.agent_id)
        self.learner = None
        if self.policy is None:  # the learner in this object (one process)
            from trainer.learners import learn, learner_for

            self.learner = self.policy = learner_for(self.config, self.seed)
            self.sink = self.sink or (lambda m: self.updates.append(learn(self.learner, m)))
        self.risk = RiskSchedule(self.config)
        self.power_scale_mw = self.config.power_scale_mw or max(self.battery.max_discharge_mw,
                                                                self.battery.max_charge_mw)
        self._pending: _Pending | None = None

    @property
    def wants_counterfactual(self) -> bool:
        """The adaptive risk rule compares with the supervisor's counterfactual revenue:
        its bid, cleared in shadow by the market (:attr:`ControllerOutput.shadow`)."""
        return self.config.k_schedule == "adaptive"

    @property
    def awaiting(self) -> int | None:
        return self._pending.interval_id if self._pending is not None else None

    @property
    def scales(self) -> np.ndarray:
        return np.array([self.power_scale_mw, self.config.price_scale_aud_per_mwh])

    def _exploration(self, interval_id: int) -> np.ndarray:
        # Seeded per interval: a restarted bidder draws the same noise for an interval.
        return self.config.exploration_sigma * exploration_noise(
            self.seed * 1_000_003 + interval_id + 1)

    def _emit_pending(self, next_obs: np.ndarray, *, terminal: bool = False) -> None:
        p, self._pending = self._pending, None
        if p is None or p.outcome is None or self.sink is None:
            return
        o = p.outcome
        self.sink(Transition(
            agent_id=self.agent_id, epoch=p.epoch, interval_id=p.interval_id,
            observation=tuple(p.observation.tolist()),
            supervisor_action=tuple(p.supervisor_action.tolist()),
            actor_action=tuple(p.actor_action.tolist()),
            applied_action=o["applied_action"], k=p.k, shield_fired=o["shield_fired"],
            violations_before_shield=o["violations"], penalty_aud=o["penalty_aud"],
            revenue_aud=o["revenue_aud"], reward=o["reward"],
            next_observation=tuple(next_obs.tolist()), policy_version=p.policy_version,
            terminal=terminal))

    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput:
        obs = observation(state, telemetry)
        self._emit_pending(obs)  # the last interval's transition: learn before acting
        sup, _ = self.supervisor.supervise(state, telemetry)
        assert self.policy is not None
        t = state.interval_id
        # What does not depend on the weights is done before waiting for them.
        noise = self._exploration(t) if self.frozen_k is None and sup is not None else None
        await_policy(self.policy, obs)
        version = self.policy.version
        if sup is None:
            self.failures += 1
            self._k_out = None
            return ControllerOutput(None, None, policy_version=version)
        a_s = np.array([sup.power_mw, sup.price_aud_per_mwh]) / self.scales
        loc = np.asarray(self.policy.actor_mean(obs), dtype=np.float64)
        if noise is None:  # held-out evaluation: the policy as trained
            x, k = loc, self.frozen_k
        else:
            x = loc + noise
            k = self.risk.at(t)
            self._last_k = k
        if getattr(self.policy, "has_weights", True) is False:
            k = 0.0  # no valid weights yet: the supervisor alone
        power = k * x[0] * self.scales[0] + (1.0 - k) * sup.power_mw
        price = k * x[1] * self.scales[1] + (1.0 - k) * sup.price_aud_per_mwh
        proposed = Bid(agent_id=self.agent_id, interval_id=t,
                       price_aud_per_mwh=float(price), power_mw=float(power))
        self._pending = _Pending(obs, a_s, x, t, state.epoch, k, version)
        self._k_out = k
        return ControllerOutput(proposed, sup, actor_bid_power_mw=float(x[0] * self.scales[0]),
                                k=k, policy_version=version,
                                shadow=sup if self.wants_counterfactual else None)

    def observe(self, outcome: Outcome, decision: ShieldDecision) -> None:
        """The outcome of the last decision: its realised revenue, the shield's verdict
        (the violations of the proposed bid before the shield) and, for the adaptive risk
        rule, the supervisor's bid cleared in shadow (0 AUD where none was)."""
        if self._pending is None:
            return
        revenue_aud = outcome.revenue_aud
        supervisor_counterfactual_aud = outcome.shadow[1] if outcome.shadow is not None else 0.0
        cost = penalty_aud(decision.proposed, self.config)
        bid = decision.bid
        applied = ((bid.power_mw / self.scales[0], bid.price_aud_per_mwh / self.scales[1])
                   if bid is not None else (0.0, 0.0))
        self._pending.outcome = {
            "applied_action": tuple(float(v) for v in applied),
            "shield_fired": decision.fired,
            "violations": decision.proposed.kinds,
            "penalty_aud": float(cost),
            "revenue_aud": float(revenue_aud),
            "reward": float((revenue_aud - cost) * self.config.reward_scale),
        }
        self.risk.record(revenue_aud, supervisor_counterfactual_aud)

    def freeze(self) -> None:
        """Stop learning (held-out evaluation): the actor's mean, no exploration, no
        updates, and the risk factor the training ended with."""
        self.finish()
        self.frozen_k = self._last_k
        self.sink = None
        if isinstance(self.supervisor, Learner):  # a learned price response stays as learned
            self.supervisor.freeze()

    def finish(self) -> None:
        """End of the run: the last transition has no next state and is not learned."""
        self._pending = None

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = {}
        if self.learner is not None:  # (the bidder service's learner is the trainer's)
            out["mpc_failures"] = self.failures
            out["learner"] = {"updates": len(self.updates), "policy_version": self.learner.version,
                              "final_k": float(self._k_out) if self._k_out is not None else 0.0}
        return out
