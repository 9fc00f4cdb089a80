"""Controllers: what turns a market state and the plant's telemetry into a bid.

A controller proposes a bid and names the supervisor's bid the shield falls back to.
For the MPC controller they are the same bid (its own, supervised by nobody but the
shield); the learned controller of the trainer issue proposes a blend.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from bidder.mpc import MPCError, MPCPlan, PriceTakerMPC
from foundation.config import BatteryConfig, MPCConfig
from gateway.messages import Bid, MarketState, Telemetry

__all__ = ["Controller", "ControllerOutput", "MPCController", "MPCProblem"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControllerOutput:
    proposed: Bid | None
    """The bid the controller wants to send (None: no bid)."""
    supervisor: Bid | None
    """The supervisor's bid: the shield's fallback."""
    actor_bid_power_mw: float | None = None
    k: float | None = None
    policy_version: int | None = None
    """Learned controllers only: see :class:`gateway.messages.BidInfo`."""
    shadow: Bid | None = None
    """A bid for the market to clear in shadow (the residual learner's counterfactual)."""
    predicted_price_aud_per_mwh: float | None = None
    trust_score_aud: float | None = None


class Controller(Protocol):
    name: str

    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput: ...


@dataclass(frozen=True)
class MPCProblem:
    """One MPC problem as solved (kept when recording, for the MILP cross-check)."""

    interval_id: int
    price_forecast_aud_per_mwh: np.ndarray
    soe_mwh: float
    plan: MPCPlan


@dataclass
class MPCController:
    """The paper's MPC bidder: price = forecast price of the interval, quantity = the
    first step of the plan (+ generator offer when discharging, - load when charging)."""

    battery: BatteryConfig
    energy_hours: float
    config: MPCConfig
    agent_id: str = "battery"
    record: bool = False
    """Keep every problem in :attr:`problems` (for cross-checks; costs memory)."""
    name: str = "mpc"
    problems: list[MPCProblem] = field(default_factory=list)
    failures: int = 0
    """Intervals where the MPC could not plan (no bid was made)."""

    def __post_init__(self) -> None:
        self.mpc = PriceTakerMPC(self.battery, self.energy_hours, self.config)

    def supervise(self, state: MarketState, telemetry: Telemetry) -> tuple[Bid | None, MPCPlan | None]:
        forecast = np.asarray(state.price_forecast_aud_per_mwh, dtype=float)
        try:
            plan = self.mpc.plan(forecast, telemetry.soe_mwh)
        except MPCError as exc:
            self.failures += 1
            log.warning("interval %d: no MPC bid (%s)", state.interval_id, exc)
            return None, None
        if self.record:
            self.problems.append(MPCProblem(state.interval_id, forecast, telemetry.soe_mwh, plan))
        bid = Bid(agent_id=self.agent_id, interval_id=state.interval_id,
                  price_aud_per_mwh=float(forecast[0]), power_mw=plan.first_power_mw)
        return bid, plan

    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput:
        bid, _ = self.supervise(state, telemetry)
        return ControllerOutput(proposed=bid, supervisor=bid)
