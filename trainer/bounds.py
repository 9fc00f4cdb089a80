"""What a learner may be told: bounds on every number of a Transition and a PolicyAction.

A decoded message is finite, but one finite number can still poison a learner: a reward
of 1e39 overflows float32 and the weights turn NaN for good. Every field is bounded by
what the battery and the market's price limits make possible (a real bidder can never
send more), with room for an actor that proposes the infeasible:

======================  =====================================================================
field                   bound
======================  =====================================================================
prices                  the widest floor and cap in force from the run's first interval on
                        (a feed runs on dates after its config's span; caps only rise)
state of energy         [min - 1 MWh, capacity + 1 MWh]
step of day             [0, steps per day)
demand                  [-100 GW, 100 GW]
supervisor, applied     the battery's powers and the price limits, normalised
actor action            ten times that box (the shield cuts it, the penalty teaches)
revenue                 price bound x largest power x interval hours (1 h at least: the
                        authors' accounting moves MW x 1 h each step)
penalty                 [0, the penalty of the actor's largest proposal]
reward                  reward scale x (revenue + penalty) bounds (the residual learner's
                        advantage: reward scale x twice the revenue bound)
k                       [0, 1]
residual features       [-5, 5] (they are clipped there); its own scales
======================  =====================================================================

:func:`check_bounds` names the first field outside its bound (:class:`BoundsError`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foundation.config import ScenarioConfig
from foundation.price_limits import nem_price_limits

__all__ = ["ACTOR_SLACK", "BoundsError", "LearnerBounds", "NonFiniteUpdate", "check_action",
           "check_bounds", "check_observation"]

ACTOR_SLACK = 10.0
"""How far outside the feasible box an actor's proposal may be (in multiples of it)."""

_DEMAND_MW = 100_000.0
_SOE_SLACK_MWH = 1.0


class BoundsError(ValueError):
    """A message field outside what the battery and the market make possible (the text
    names the field, its value and the bound)."""


class NonFiniteUpdate(ArithmeticError):
    """An update refused: it would have made a weight non-finite (undone, the last good
    weights kept), or its input is not finite in the learner's float32."""


@dataclass(frozen=True)
class LearnerBounds:
    """The bounds of one scenario (:meth:`from_config`)."""

    price_lo: float
    price_hi: float
    soe_lo: float
    soe_hi: float
    steps_per_day: int
    power_mw: float
    """The battery's largest power (discharge or charge)."""
    power_scale_mw: float
    price_scale_aud_per_mwh: float
    revenue_aud: float
    penalty_aud: float
    reward: float
    residual: bool
    """The residual learner's (its features and reward), else the paper learner's."""

    @classmethod
    def from_config(cls, config: ScenarioConfig, *, residual: bool = False) -> LearnerBounds:
        """The bounds of ``config``'s scenario for the paper learner, or for the residual
        one (its own scales)."""
        b, sac, res = config.battery, config.supervised_ac, config.residual
        limits = nem_price_limits()
        start = np.datetime64(config.data.start, "m") - np.timedelta64(
            config.data.resolution_min, "m")
        # The row in force at the run's first interval, and every later one.
        first = max(int(np.searchsorted(limits.effective_from, start, side="right")) - 1, 0)
        lo = float(limits.floor_aud_per_mwh[first:].min())
        hi = float(limits.cap_aud_per_mwh[first:].max())
        price = max(abs(lo), abs(hi))
        power = max(b.max_discharge_mw, b.max_charge_mw)
        hours = max(config.interval_hours, 1.0)
        revenue = price * power * hours
        actor_mw, actor_price = ACTOR_SLACK * power, ACTOR_SLACK * price
        penalty = max(sac.penalty_non_finite_aud,
                      sac.penalty_aud_per_mw * actor_mw
                      + sac.penalty_aud_per_mwh * actor_mw * hours
                      + sac.penalty_aud_per_aud_per_mwh * actor_price)
        return cls(
            price_lo=lo, price_hi=hi, soe_lo=b.soe_min_mwh - _SOE_SLACK_MWH,
            soe_hi=b.energy_capacity_mwh + _SOE_SLACK_MWH,
            steps_per_day=round(24 * 60 / config.data.resolution_min), power_mw=power,
            power_scale_mw=power if residual else (sac.power_scale_mw or power),
            price_scale_aud_per_mwh=(res if residual else sac).price_scale_aud_per_mwh,
            revenue_aud=revenue, penalty_aud=0.0 if residual else penalty,
            reward=(res.reward_scale * 2 * revenue if residual
                    else sac.reward_scale * (revenue + penalty)),
            residual=residual)

    # ------------------------------------------------------------ the boxes
    def observation(self) -> list[tuple[float, float]]:
        """The paper learner's state: forecast, last price, SoE, step, demand."""
        return [(self.price_lo, self.price_hi), (self.price_lo, self.price_hi),
                (self.soe_lo, self.soe_hi), (0.0, self.steps_per_day - 1.0),
                (-_DEMAND_MW, _DEMAND_MW)]

    def action(self, slack: float = 1.0) -> list[tuple[float, float]]:
        """A normalised [power, price] action, ``slack`` times the feasible box."""
        p = slack * self.power_mw / self.power_scale_mw
        q = slack * max(abs(self.price_lo), abs(self.price_hi)) / self.price_scale_aud_per_mwh
        return [(-p, p), (-q, q)]


def _within(v: float, lo: float, hi: float) -> bool:
    return math.isfinite(v) and lo - 1e-9 * max(1.0, abs(lo)) <= v <= hi + 1e-9 * max(1.0, abs(hi))


def _inside(name: str, values, box) -> None:
    for i, (v, (lo, hi)) in enumerate(zip(values, box, strict=True)):
        if not _within(v, lo, hi):
            raise BoundsError(f"{name}[{i}] = {v!r} is outside [{lo:g}, {hi:g}]")


def _scalar(name: str, v: float, lo: float, hi: float) -> None:
    if not _within(v, lo, hi):
        raise BoundsError(f"{name} = {v!r} is outside [{lo:g}, {hi:g}]")


def check_bounds(bounds: LearnerBounds, msg) -> None:
    """:class:`BoundsError` naming the first field of a Transition ``msg`` that no real
    bidder of this scenario could send (sizes are checked before, by the learner)."""
    for name in ("observation", "next_observation"):
        values = getattr(msg, name)
        _inside(name, values, [(-5.0, 5.0)] * len(values) if bounds.residual
                else bounds.observation())
    _scalar("reward", msg.reward, -bounds.reward, bounds.reward)
    _inside("supervisor_action", msg.supervisor_action, bounds.action())
    _inside("actor_action", msg.actor_action, bounds.action(ACTOR_SLACK))
    _inside("applied_action", msg.applied_action, bounds.action())
    _scalar("k", msg.k, 0.0, 1.0)
    _scalar("revenue_aud", msg.revenue_aud, -bounds.revenue_aud, bounds.revenue_aud)
    _scalar("penalty_aud", msg.penalty_aud, 0.0, bounds.penalty_aud)


def check_observation(bounds: LearnerBounds, observation) -> None:
    """:class:`BoundsError` unless the paper learner's raw state is within bounds (an
    ActionQuery's)."""
    _inside("observation", observation, bounds.observation())


def check_action(bounds: LearnerBounds, msg) -> None:
    """:class:`BoundsError` unless a PolicyAction's observation and actor mean are
    within what this scenario allows."""
    check_observation(bounds, msg.observation)
    _inside("actor_mean", msg.actor_mean, bounds.action(ACTOR_SLACK))
