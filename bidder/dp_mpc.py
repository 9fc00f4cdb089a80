"""The exact price-maker MPC: the planner of :mod:`bidder.planner` on a price response,
re-solved every interval, the first step bid.

``mpc_dp_known`` plans on the emulator's own stack (:class:`~bidder.response.KnownStack`:
an upper bound, perfect knowledge of the market); ``mpc_dp_learned`` on the stack it
learns online (:class:`~bidder.response.LearnedStack`) from what the bidder sees: the
public forecast (the no-battery price at the forecast demand, when the market's forecast
is that: ``forecast_source`` ``no_battery_price``) and, each interval, its own dispatch
(from the change in its state of energy) with the clearing price.

The offer is priced so that the planned quantity clears (``offer_pricing``):

- ``step`` (the default): a sale just below the price the model predicts with it
  dispatched, by ``margin_aud_per_mwh`` (1 cent): every offer below the marginal one is
  cheaper than that, so the whole quantity clears at the predicted price; a purchase just
  above it.
- ``margin``: the same, a whole dollar away (the secant MPC's rule; with steps a dollar
  apart, as in the paper's stack, an offer then ties with the step below).
- ``floor``: sell at the market floor and buy at the cap: the quantity always clears,
  at whatever price the others set.
- ``value``: at the value of the energy the quantity moves, by the plan's own value of
  the state of energy after this interval (V1): sell q MW at (V1(s) - V1(s - q h)) /
  (q h), buy at (V1(s + q h) - V1(s)) / (q h), $/MWh. The plan chose q because the
  predicted price beats that value, so with a perfect forecast it clears as ``step``
  does; when the forecast misses, the offer clears exactly when the price still pays for
  the energy (the storage operator's opportunity-cost offer), instead of only when the
  price is on the forecast's side (``step``) or always (``floor``).

With ``bids: curve`` (or ``bands``) it offers, instead of that one priced quantity, the
plan's whole value of stored energy as an offer curve (:mod:`bidder.curve`), and the pair
above becomes the shield's fallback.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import msgspec
import numpy as np

from bidder.controller import ControllerOutput, LearnedCurve, ModelLearner
from bidder.curve import (
    LEVELS_AUD_PER_MWH,
    curve_bands,
    day_ladder,
    limit_purchases,
    nem_bands,
    supply_curve,
    value_curve,
)
from bidder.planner import DPPlan, DPPlanner
from bidder.response import LearnedImpact, LearnedStack, ResponseModel
from bidder.scenarios import ErrorScenarios
from foundation.bands import trading_day
from foundation.battery import dispatch_for
from foundation.config import BatteryConfig
from gateway.messages import Bid, MarketState, Telemetry

__all__ = ["DPMPCController", "OfferPricing"]

log = logging.getLogger(__name__)

OfferPricing = Literal["step", "margin", "floor", "value"]


@dataclass
class DPMPCController(ModelLearner):
    """The exact price-maker MPC bidder."""

    battery: BatteryConfig
    energy_hours: float
    interval_hours: float
    response: ResponseModel
    agent_id: str = "battery"
    name: str = "mpc_dp"
    cells: int = 200
    first_step_mw: float = 0.5
    offer_pricing: OfferPricing = "step"
    margin_aud_per_mwh: float = 0.01
    learn_from_forecast: bool = True
    """Take (forecast demand, forecast price) of each interval as a point of the curve
    when the market says its forecast is the no-battery price."""
    terminal: Callable[[np.ndarray], np.ndarray] | None = None
    """Value (AUD) of the energy left at the horizon's end, on the planner's grid (None:
    worth nothing)."""
    bids: Literal["pair", "curve", "bands"] = "pair"
    """:attr:`foundation.config.MPCConfig.bids`: the plan's first step, or its value of
    stored energy as an offer curve, free or in the NEM's day bands (the pair stays the
    shield's fallback)."""
    curve: Literal["value", "supply"] = "value"
    """:attr:`foundation.config.MPCConfig.curve`."""
    curve_purchase_limit: float | None = None
    """:attr:`foundation.config.MPCConfig.curve_purchase_limit` (a share of the cap)."""
    uncertainty: Literal["none", "error_scenarios"] = "none"
    """:attr:`foundation.config.MPCConfig.uncertainty`: plan on the point forecast, or on
    its past errors' scenarios (:mod:`bidder.scenarios`)."""
    scenario_days: int = 32
    """:attr:`foundation.config.MPCConfig.scenario_days`."""
    persistence: float = 1.0
    """:attr:`foundation.config.MPCConfig.scenario_persistence`."""
    horizon: int = 48
    """The longest forecast it plans on (the scenarios' width)."""
    record: bool = False
    failures: int = 0
    """Kept for the summary (the planner cannot fail: idling is always a plan)."""
    last_plan: DPPlan | None = field(default=None, init=False)
    _ladder: tuple[str, tuple[float, ...]] | None = field(default=None, init=False)
    """``bids: bands``: the trading day and its ten band prices."""
    _last: tuple[float, float, float, float] | None = field(default=None, init=False)
    """(demand forecast, soe before, bid MW, price forecast) of the previous interval."""
    _last_id: int | None = field(default=None, init=False)
    _scenarios: ErrorScenarios | None = field(default=None, init=False)
    last_paths: np.ndarray | None = field(default=None, init=False)
    """``uncertainty: error_scenarios``: the price scenarios of the last plan."""

    def __post_init__(self) -> None:
        self.planner = DPPlanner(self.battery, self.energy_hours, self.interval_hours,
                                 cells=self.cells, first_step_mw=self.first_step_mw)

    # ------------------------------------------------------------------ learning
    @property
    def learns(self) -> bool:
        return isinstance(self.response, (LearnedStack, LearnedImpact)) and not self.response.frozen

    def freeze(self) -> None:
        """Stop learning the response (held-out evaluation)."""
        if isinstance(self.response, (LearnedStack, LearnedImpact)):
            self.response.freeze()

    def dispatched_mw(self, soe_before: float, soe_after: float) -> float:
        """The MW the plant moved in the last interval, from its state of energy."""
        return dispatch_for(self.battery, soe_after - soe_before, self.energy_hours)

    def _learn(self, state: MarketState, telemetry: Telemetry) -> None:
        if not self.learns:
            return
        model = self.response
        stack = isinstance(model, LearnedStack)
        if (stack and self.learn_from_forecast
                and state.forecast_source in ("", "no_battery_price")
                and state.price_forecast_aud_per_mwh):
            model.observe(state.demand_forecast_mw[0], state.price_forecast_aud_per_mwh[0])
        if self._last is None or state.last_clearing_price_aud_per_mwh is None:
            return
        demand, soe_before, bid_mw, forecast = self._last
        q = self.dispatched_mw(soe_before, telemetry.soe_mwh)
        # Only fully dispatched (or idle) intervals: a partly dispatched battery was the
        # marginal offer and set the price itself.
        if abs(q - bid_mw) > 1e-6 * max(1.0, abs(bid_mw)):
            return
        if stack:
            model.observe(demand - q, state.last_clearing_price_aud_per_mwh)
        else:
            assert isinstance(model, LearnedImpact)
            model.observe(q, state.last_clearing_price_aud_per_mwh, forecast)

    def learned_curve(self) -> LearnedCurve | None:
        """The learned merit order as steps: (start MW of each step, its price, the largest
        MW observed, points); None for a known stack, a learned impact (no fixed curve to
        draw) or before any point."""
        model = self.response
        if not isinstance(model, LearnedStack) or model.n_points == 0:
            return None
        ux, fit = model.curve()
        start = np.concatenate([[0], np.flatnonzero(np.diff(fit) > 1e-9) + 1])
        return ux[start], fit[start], float(ux[-1]), model.n_points

    # ------------------------------------------------------------------ bidding
    def price_for(self, plan: DPPlan, state: MarketState, soe_mwh: float) -> float:
        q, predicted = plan.first_power_mw, plan.predicted_price_aud_per_mwh
        cap, floor = state.price_cap_aud_per_mwh, state.price_floor_aud_per_mwh
        if q == 0.0:
            return min(max(predicted, floor), cap)
        if self.offer_pricing == "floor":
            return floor if q > 0 else cap
        if self.offer_pricing == "value":
            after = float(self.planner.soe_after(soe_mwh, np.array([q]))[0])
            v = np.interp([soe_mwh, after], plan.grid_mwh, plan.value_next_aud)
            # Revenue q x price x h must make up the value the move gives up (a sale) or
            # the purchase must cost no more than it adds (a buy): the same expression.
            return min(max(float(v[0] - v[1]) / (q * self.interval_hours), floor), cap)
        margin = 1.0 if self.offer_pricing == "margin" else self.margin_aud_per_mwh
        price = predicted - margin if q > 0 else predicted + margin
        return min(max(price, floor), cap)

    def no_battery_price(self, state: MarketState, telemetry: Telemetry) -> float | None:
        """The last interval's price without this battery, as it estimates it: the clearing
        price less the impact its response model gives its own dispatch (None: not the
        interval just before, or no price)."""
        if (self._last is None or self._last_id is None
                or state.interval_id != self._last_id + 1
                or state.last_clearing_price_aud_per_mwh is None):
            return None
        demand, soe_before, _, forecast = self._last
        q = self.dispatched_mw(soe_before, telemetry.soe_mwh)
        cap, floor = state.price_cap_aud_per_mwh, state.price_floor_aud_per_mwh
        at = self.response.prices(np.array([demand - q, demand]), np.full(2, demand),
                                  np.full(2, cap), np.full(2, floor), np.full(2, forecast))
        return float(state.last_clearing_price_aud_per_mwh) - float(at[0] - at[1])

    def _paths(self, state: MarketState, telemetry: Telemetry,
               forecast: np.ndarray) -> np.ndarray:
        """This gate's price scenarios (the forecast's past errors added to it)."""
        if self._scenarios is None:
            self._scenarios = ErrorScenarios(max(1, state.steps_per_day),
                                             max(self.horizon, forecast.size),
                                             self.scenario_days)
        price = self.no_battery_price(state, telemetry)
        if price is not None:
            assert self._last_id is not None
            self._scenarios.observe_price(self._last_id, price)
        self._scenarios.observe_forecast(state.interval_id, forecast)
        return self._scenarios.paths(state.interval_id, forecast,
                                     floor_aud_per_mwh=state.price_floor_aud_per_mwh,
                                     cap_aud_per_mwh=state.price_cap_aud_per_mwh)

    def supervise(self, state: MarketState, telemetry: Telemetry) -> tuple[Bid | None, DPPlan]:
        self._learn(state, telemetry)
        demand = np.asarray(state.demand_forecast_mw, float)
        forecast = np.asarray(state.price_forecast_aud_per_mwh, float)
        k = demand.size
        paths = (self._paths(state, telemetry, forecast)
                 if self.uncertainty == "error_scenarios" else None)
        self.last_paths = paths
        plan = self.planner.plan(telemetry.soe_mwh, demand,
                                 np.full(k, state.price_cap_aud_per_mwh),
                                 np.full(k, state.price_floor_aud_per_mwh), self.response,
                                 terminal=self.terminal, price_forecast=forecast,
                                 price_scenarios=paths, persistence=self.persistence)
        self.last_plan = plan
        price = self.price_for(plan, state, telemetry.soe_mwh)
        self._last = (float(demand[0]), telemetry.soe_mwh, plan.first_power_mw,
                      float(forecast[0]))
        self._last_id = int(state.interval_id)
        bid = Bid(agent_id=self.agent_id, interval_id=state.interval_id,
                  price_aud_per_mwh=price, power_mw=plan.first_power_mw)
        return bid, plan

    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput:
        bid, plan = self.supervise(state, telemetry)
        if self.bids == "pair" or bid is None:
            return ControllerOutput(proposed=bid, supervisor=bid)
        return ControllerOutput(proposed=self.curve_bid(bid, plan, state, telemetry),
                                supervisor=bid)

    def curve_bid(self, pair: Bid, plan: DPPlan, state: MarketState,
                  telemetry: Telemetry) -> Bid:
        """The plan's value of stored energy as an offer curve (:mod:`bidder.curve`); the
        pair's price and MW stay as the intended point."""
        if self.curve == "supply":
            f0 = float(state.price_forecast_aud_per_mwh[0])
            levels = np.unique(np.append(LEVELS_AUD_PER_MWH, f0))
            q, p = self.planner.scenario_points(
                plan, telemetry.soe_mwh, self.response, float(state.demand_forecast_mw[0]),
                state.price_cap_aud_per_mwh, state.price_floor_aud_per_mwh, f0, levels)
            curve = supply_curve(q, p, int(np.searchsorted(levels, f0)))
        else:
            q, v = self.planner.values_after(plan, telemetry.soe_mwh)
            curve = value_curve(q, v, self.interval_hours)
        day = trading_day(state.interval_end)
        floor, cap = state.price_floor_aud_per_mwh, state.price_cap_aud_per_mwh
        if self.curve_purchase_limit is not None:
            curve = limit_purchases(curve, self.curve_purchase_limit * cap)
        if self.bids == "curve":
            bands = curve_bands(curve, day, floor_aud_per_mwh=floor, cap_aud_per_mwh=cap)
            return msgspec.structs.replace(pair, bands=bands)
        if self._ladder is None or self._ladder[0] != day:  # the day's first bid sets them
            steps = max(1, min(len(state.price_forecast_aud_per_mwh), state.steps_per_day))
            self._ladder = (day, day_ladder(np.asarray(state.price_forecast_aud_per_mwh[:steps]),
                                            curve, floor_aud_per_mwh=floor,
                                            cap_aud_per_mwh=cap))
        bands = nem_bands(curve, self._ladder[1], day, soe_mwh=telemetry.soe_mwh)
        return msgspec.structs.replace(pair, bands=bands)

