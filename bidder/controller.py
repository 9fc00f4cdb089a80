"""The controller contract: what turns a market state and the plant's telemetry into a
bid, and what a controller that learns is told afterwards.

A :class:`Controller` proposes a bid and names the supervisor's bid the shield falls back
to (for an MPC they are the same bid: its own, supervised by nobody but the shield). A
:class:`Learner` is also told, once its interval has cleared, the :class:`Outcome` and the
shield's verdict, and can be frozen (held-out evaluation). The in-process loop and the
bidder service make exactly the same calls, through :class:`bidder.agent.BidderCore`:
``act`` every interval, ``observe`` with the last interval's outcome before the next act,
``finish`` at the end, and each controller's :meth:`Controller.summary` for its run's
``summary.json``. Nothing else of a controller is read from outside.

Adding a controller: its module, and a :class:`bidder.registry.ControllerSpec` (see
``docs/controllers.md``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from bidder.mpc import MPCError, MPCPlan, PriceTakerMPC
from foundation.config import BatteryConfig, MPCConfig
from gateway.messages import Bid, MarketState, Telemetry

if TYPE_CHECKING:
    from bidder.shield import ShieldDecision

__all__ = ["Controller", "ControllerOutput", "LearnedCurve", "Learner", "MPCController",
           "MPCProblem", "ModelLearner", "Outcome"]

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
    """A bid for the market to clear in shadow, alone and not applied: a learner's
    counterfactual (the residual learner's other bid; the paper learner's supervisor under
    its adaptive risk rule). Its outcome comes back in :attr:`Outcome.shadow`."""
    shadow_soe_mwh: float | None = None
    """The state of energy ``shadow`` is made from (None: the plant's): a shadow
    trajectory's (the value learner's trust rule)."""
    predicted_price_aud_per_mwh: float | None = None
    trust_score_aud: float | None = None


@dataclass(frozen=True)
class Outcome:
    """What the market made of one interval's bid: the same whether the environment (in
    one process) or the market's Dispatch message (as services) says it."""

    interval_id: int
    revenue_aud: float
    """Clearing price x dispatched MW x interval hours."""
    dispatched_mw: float
    """+ discharge, - charge."""
    shadow: tuple[float, float] | None = None
    """The shadow bid (:attr:`ControllerOutput.shadow`) cleared alone: (dispatched MW,
    revenue AUD); None when there was none, or the market cleared none."""


LearnedCurve = tuple[np.ndarray, np.ndarray, float, int]
"""A learned merit order as steps: (start MW of each step, its price $/MWh, the largest MW
observed, points learned from)."""


class Controller(Protocol):
    """Every controller. The methods with a body are defaults that a controller class
    inheriting this protocol gets."""

    name: str

    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput:
        """The bid for ``state`` from the plant's ``telemetry``."""
        ...

    def summary(self) -> dict[str, object]:
        """What the run's ``summary.json`` says of this controller (beyond its bids)."""
        return {}

    def learned_curve(self) -> LearnedCurve | None:
        """The merit order it has learned, for the view and the summary (None: none)."""
        return None


@runtime_checkable
class Learner(Controller, Protocol):
    """A controller that learns online: a policy learner from each interval's outcome, a
    model-based one from what the market shows it. Held-out evaluation freezes it and
    goes on with the same object (a fixed controller is built afresh instead)."""

    @property
    def awaiting(self) -> int | None:
        """The interval whose :class:`Outcome` it waits for before its next decision (None:
        it learns from the market state alone)."""
        ...

    def observe(self, outcome: Outcome, decision: ShieldDecision) -> None:
        """The outcome of the last decision, and the shield's verdict on its proposal."""
        ...

    def freeze(self) -> None:
        """Stop learning: act as learned (held-out evaluation)."""
        ...

    def finish(self) -> None:
        """The run has ended (a pending transition has no next state)."""
        ...


class ModelLearner(Learner, Protocol):
    """A model-based controller that learns its model of the market inside :meth:`decide`
    from what the next state shows (the clearing price, its own dispatch in the
    telemetry): no outcome to wait for."""

    @property
    def awaiting(self) -> int | None:
        return None

    def observe(self, outcome: Outcome, decision: ShieldDecision) -> None:
        return None

    def finish(self) -> None:
        return None


@dataclass(frozen=True)
class MPCProblem:
    """One MPC problem as solved (kept when recording, for the MILP cross-check)."""

    interval_id: int
    price_forecast_aud_per_mwh: np.ndarray
    soe_mwh: float
    plan: MPCPlan


@dataclass
class MPCController(Controller):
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

    def summary(self) -> dict[str, object]:
        return {"mpc_failures": self.failures}
