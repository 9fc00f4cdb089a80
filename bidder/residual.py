"""The residual learner's bidder side (``residual_ac``): its supervisor's bid, the
learner's correction to it, the trust rule that decides which goes out, and the
advantage the learner is taught with (the learner itself: :mod:`trainer.residual`).

Each interval t:

1. the supervisor, the exact price-maker MPC on the stack it learns
   (:class:`~bidder.dp_mpc.DPMPCController`), plans and bids;
2. the learner proposes a correction (its actor's output plus seeded exploration) to that
   bid's MW and price; the proposal is kept feasible for the plant by construction;
3. **the trust rule**: the proposal goes out only while the learner has authority,
   otherwise the supervisor's bid does; the bid that does not go out is cleared by the
   market *in shadow* (``BidInfo.shadow_*``: the emulator clears it without applying it,
   the feed adapter settles it by its shadow rule; in one process, the environment clears
   it), so both are judged on the same interval; a market that answers no shadow request
   gets the response model's estimate instead (:meth:`ResidualController.estimate`);
4. once t has cleared: advantage = [r(proposal) - r(supervisor)] + [V1(s_proposal) -
   V1(s_supervisor)] (V1: the supervisor's value of the state of energy each leads to),
   one transition for the learner, and the trust rule's window moves on.

What is proposed: without authority, every other interval the learner's policy as it
would act (its actor's mean: an *evaluation*), and in between the policy plus seeded
exploration (a *trial*: learning data only); with authority, its policy, the supervisor's
bid in shadow (an evaluation). Every proposal is a transition for the learner; only
evaluations count for the trust rule. The learner has authority while the advantage
summed over its last ``trust_window`` evaluations is above ``trust_margin_aud`` and
``trust_z`` standard errors above zero, once it has had ``trust_min`` of them and its
warm-up is over; it loses it at the first window that is not. Exploration costs nothing (trials only ever run in shadow), and a learner
that does not beat its supervisor never acts: on such a market the bids are the
supervisor's, exactly.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from bidder.controller import ControllerOutput, LearnedCurve, Learner, Outcome
from bidder.dp_mpc import DPMPCController
from bidder.learned import await_policy
from bidder.planner import DPPlan
from bidder.shield import ShieldDecision
from foundation.battery import power_range_now, soe_after
from foundation.config import BatteryConfig, ResidualConfig
from gateway.messages import Bid, MarketState, Telemetry, Transition

__all__ = ["ResidualController"]

log = logging.getLogger(__name__)


@dataclass
class _Pending:
    interval_id: int
    epoch: str
    observation: np.ndarray
    action: np.ndarray
    """The explored correction, in [-1, 1]^2."""
    supervisor: Bid
    proposal: Bid
    authority: bool
    evaluation: bool
    """The proposal is the policy as it would act (it counts for the trust rule)."""
    soe_mwh: float
    plan: DPPlan
    version: int
    market: tuple[float, float, float, float]
    """(demand forecast MW, cap, floor, price forecast) of the interval: to estimate the
    other bid's outcome when the market does not clear it in shadow."""


@dataclass
class ResidualController(Learner):
    battery: BatteryConfig
    energy_hours: float
    config: ResidualConfig
    supervisor: DPMPCController
    seed: int = 0
    agent_id: str = "battery"
    policy: object | None = None
    """What acts: anything with ``version``, ``actor_mean(observation)`` (and
    ``has_weights``); None: the learner in this object."""
    sink: Callable[[Transition], None] | None = None
    name: str = "residual_ac"
    failures: int = 0
    frozen: bool = False
    authority: bool = False
    evaluations: int = 0
    window: deque = field(default_factory=deque)
    updates: list = field(default_factory=list)
    """The learner's training metrics (:func:`trainer.learners.learn`; in one process)."""
    advantages: dict = field(default_factory=lambda: {"n": 0, "positive": 0,
                                                      "positive_aud": 0.0, "negative_aud": 0.0})
    """Every proposal's advantage over the supervisor, counted (trials and evaluations)."""
    decisions: int = 0
    with_authority: int = 0
    """Decisions made, and those made with authority (its proposal went out)."""
    _last_authority: bool = False

    def __post_init__(self) -> None:
        self.window = deque(maxlen=self.config.trust_window)
        self.learner = None
        if self.policy is None:  # the learner in this object (one process)
            from trainer.learners import learn, learner_for

            self.learner = self.policy = learner_for(self.config, self.seed)
            self.sink = self.sink or (lambda m: self.updates.append(learn(self.learner, m)))
        self.power_scale_mw = max(self.battery.max_discharge_mw, self.battery.max_charge_mw)
        self.max_mw = self.config.max_power_share * self.power_scale_mw
        self.demand_scale_mw: float | None = None
        self._pending: _Pending | None = None

    # ------------------------------------------------------------------ features
    def features(self, state: MarketState, telemetry: Telemetry, sup: Bid, plan: DPPlan) -> np.ndarray:
        from trainer.networks import scaled

        c, b = self.config, self.battery
        d = float(state.demand_forecast_mw[0])
        if self.demand_scale_mw is None:
            self.demand_scale_mw = max(abs(d), 1.0)
        angle = 2 * math.pi * state.step_of_day / max(state.steps_per_day, 1)
        ps = c.price_scale_aud_per_mwh
        predicted = plan.predicted_price_aud_per_mwh
        moves = np.array([sup.power_mw + self.max_mw, sup.power_mw - self.max_mw])
        forecast = float(state.price_forecast_aud_per_mwh[0]) if state.price_forecast_aud_per_mwh \
            else predicted
        around = self.supervisor.response.prices(
            d - moves, np.full(2, d), np.full(2, state.price_cap_aud_per_mwh),
            np.full(2, state.price_floor_aud_per_mwh), np.full(2, forecast))
        return np.array([
            math.sin(angle), math.cos(angle),
            scaled(telemetry.soe_mwh, b.energy_capacity_mwh),
            scaled(sup.power_mw, self.power_scale_mw),
            scaled(predicted, ps), scaled(forecast, ps),
            scaled(d, self.demand_scale_mw),
            scaled(float(around[0]) - predicted, ps), scaled(float(around[1]) - predicted, ps),
        ], dtype=np.float64)

    def _exploration(self, interval_id: int) -> np.ndarray:
        # Seeded per interval: a restarted bidder draws the same noise for an interval.
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + interval_id + 7)
        return self.config.exploration_sigma * torch.randn(2, generator=g,
                                                           dtype=torch.float64).numpy()

    def _feasible_mw(self, power_mw: float, telemetry: Telemetry) -> float:
        """``power_mw`` within the power limits and what the state of energy allows."""
        up, down = power_range_now(self.battery, telemetry, self.energy_hours)
        return float(min(max(power_mw, -down * (1 - 1e-12)), up * (1 - 1e-12)))

    # ------------------------------------------------------------------ acting
    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput:
        sup, plan = self.supervisor.supervise(state, telemetry)
        assert self.policy is not None
        await_policy(self.policy)  # (the trainer learned while the supervisor planned)
        version = int(self.policy.version)
        obs = self.features(state, telemetry, sup, plan)
        if getattr(self.policy, "has_weights", True):
            mean = self.policy.actor_mean(torch.as_tensor(obs)).double().numpy()
        else:  # no weights yet: no correction of its own (exploration still evaluated)
            mean = np.zeros(2)
        evaluation = self.frozen or self.authority or state.interval_id % 2 == 0
        action = mean if evaluation else np.clip(mean + self._exploration(state.interval_id),
                                                 -1.0, 1.0)
        cap, floor = state.price_cap_aud_per_mwh, state.price_floor_aud_per_mwh
        power = self._feasible_mw(sup.power_mw + action[0] * self.max_mw, telemetry)
        price = min(max(sup.price_aud_per_mwh + action[1] * self.config.max_price_aud_per_mwh,
                        floor), cap)
        proposal = Bid(agent_id=self.agent_id, interval_id=state.interval_id,
                       price_aud_per_mwh=float(price), power_mw=power)
        out, shadow = (proposal, sup) if self.authority else (sup, proposal)
        self.decisions += 1
        self.with_authority += self.authority
        self._last_authority = self.authority
        self._pending = _Pending(state.interval_id, state.epoch, obs, action, sup, proposal,
                                 self.authority, evaluation, telemetry.soe_mwh, plan, version,
                                 (float(state.demand_forecast_mw[0]), cap, floor,
                                  float(state.price_forecast_aud_per_mwh[0])
                                  if state.price_forecast_aud_per_mwh else math.nan))
        return ControllerOutput(out, sup, actor_bid_power_mw=power,
                                k=1.0 if self.authority else 0.0, policy_version=version,
                                shadow=shadow,
                                predicted_price_aud_per_mwh=plan.predicted_price_aud_per_mwh,
                                trust_score_aud=float(sum(self.window)))

    # ------------------------------------------------------------------ learning
    @property
    def awaiting(self) -> int | None:
        return self._pending.interval_id if self._pending is not None else None

    def observe(self, outcome: Outcome, decision: ShieldDecision) -> None:
        """The outcome of the last decision: the applied bid's revenue and dispatch, and
        the market's shadow clearing of the other bid (``(dispatched MW, revenue AUD)``)."""
        p, self._pending = self._pending, None
        if p is None:
            return
        revenue_aud, dispatched_mw, shadow = (outcome.revenue_aud, outcome.dispatched_mw,
                                              outcome.shadow)
        if shadow is None:  # a market that clears no shadow bid: the model's estimate
            shadow = self.estimate(p, p.supervisor if p.authority else p.proposal)
        applied = (dispatched_mw, revenue_aud)
        prop, sup = (applied, shadow) if p.authority else (shadow, applied)
        value = lambda q: float(np.interp(soe_after(self.battery, p.soe_mwh, q, self.energy_hours), p.plan.grid_mwh,  # noqa: E731
                                          p.plan.value_next_aud))
        advantage = (prop[1] - sup[1]) + (value(prop[0]) - value(sup[0]))
        a = self.advantages
        a["n"] += 1
        a["positive"] += advantage > 0
        a["positive_aud" if advantage > 0 else "negative_aud"] += advantage
        c = self.config
        if p.evaluation:
            self.window.append(advantage)
            self.evaluations += 1
            ready = self.evaluations >= c.trust_min and p.version >= c.warmup
            was = self.authority
            self.authority = ready and self._beats_supervisor()
            if was != self.authority:
                log.info("interval %d: the learner %s authority (windowed advantage %.1f "
                         "AUD)", p.interval_id, "takes" if self.authority else "loses",
                         sum(self.window))
        if self.sink is None or self.frozen:
            return
        a = decision.bid
        self.sink(Transition(
            agent_id=self.agent_id, epoch=p.epoch, interval_id=p.interval_id,
            observation=tuple(p.observation.tolist()),
            supervisor_action=(p.supervisor.power_mw / self.power_scale_mw,
                               p.supervisor.price_aud_per_mwh / c.price_scale_aud_per_mwh),
            actor_action=tuple(float(v) for v in p.action),
            applied_action=((a.power_mw / self.power_scale_mw,
                             a.price_aud_per_mwh / c.price_scale_aud_per_mwh)
                            if a is not None else (0.0, 0.0)),
            k=1.0 if p.authority else 0.0, shield_fired=decision.fired,
            violations_before_shield=decision.proposed.kinds, penalty_aud=0.0,
            revenue_aud=float(revenue_aud), reward=float(advantage * c.reward_scale),
            next_observation=tuple(p.observation.tolist()), policy_version=p.version))

    def _beats_supervisor(self) -> bool:
        """The window's advantage is above the margin and ``trust_z`` standard errors
        above zero."""
        c = self.config
        a = np.asarray(self.window, dtype=float)
        if a.size < 2 or a.sum() <= c.trust_margin_aud:
            return False
        se = a.std(ddof=1) / math.sqrt(a.size)
        return bool(a.mean() > c.trust_z * se)

    def estimate(self, p: _Pending, bid: Bid) -> tuple[float, float]:
        """``(MW, AUD)`` the supervisor's response model expects of ``bid`` alone: dispatched
        in full when its price is on the right side of the modelled clearing price."""
        demand, cap, floor, forecast = p.market
        q = bid.power_mw
        price = float(self.supervisor.response.prices(
            np.array([demand - q]), np.array([demand]), np.array([cap]), np.array([floor]),
            np.array([forecast]))[0])
        clears = (q > 0 and bid.price_aud_per_mwh <= price) or (q < 0 and bid.price_aud_per_mwh
                                                               >= price)
        if not clears:
            return 0.0, 0.0
        return q, q * price * self.supervisor.interval_hours

    def learned_curve(self) -> LearnedCurve | None:
        """The supervisor's learned merit order (:meth:`DPMPCController.learned_curve`)."""
        return self.supervisor.learned_curve()

    def summary(self) -> dict[str, object]:
        if self.learner is None:  # (the bidder service's learner is the trainer's)
            return {}
        return {"mpc_failures": self.failures, "learner": {
            "updates": len(self.updates), "policy_version": self.learner.version,
            "final_k": 1.0 if self.decisions and self._last_authority else 0.0,
            "authority_share": (self.with_authority / self.decisions if self.decisions
                                else 0.0),
            "evaluations": self.evaluations, "advantage": dict(self.advantages)}}

    def freeze(self) -> None:
        """Held-out evaluation: the actor's mean, no exploration, no learning (the trust
        rule still watches), the supervisor's stack as learned."""
        self.frozen = True
        self.supervisor.freeze()

    def finish(self) -> None:
        self._pending = None
