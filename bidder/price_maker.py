"""Price-maker-aware MPC: the supervisor that knows its own offer moves the price.

The price-taker MPC (:mod:`bidder.mpc`) plans against the no-battery price forecast
lambda_t as if its own MW changed nothing. Here the price of step t is modelled as

    price_t(q) = lambda_t - s_t q          (q: net MW, + sells, - buys; s_t >= 0 $/MWh per MW)

so the planned revenue sum_t (lambda_t - s_t q_t) q_t h is concave in q: the same proxsuite
QPs as the price-taker (one per charge/discharge mode, warm-started), with s_t on the
Hessian's diagonal. Where s_t comes from is a :class:`PriceResponse`:

- :class:`KnownCurve`: the residual supply curve of the emulator's stack (the other
  players' offers, known exactly) at the forecast demand: s_t is the secant slope of the
  merit-order price over the battery's range, (p(D_t + P) - p(D_t - P)) / 2P. An
  upper-bound baseline: perfect knowledge of the market.
- :class:`LearnedCurve`: learned online from what the bidder itself observes, with no
  access to the other players' offers: after each interval, its dispatched MW (from the
  change in its state of energy) and the clearing price against the no-battery forecast
  of that interval give one sample of the price impact, lambda - price = s q. Slopes are
  kept per band of the forecast price (the stack is steeper where prices are high), by
  least squares through the origin, and fall back to the pooled slope, then to 0 (the
  price-taker), where a band has too few samples.

The offer price is chosen so that the planned quantity clears: an offer to sell q MW is
priced a margin below the price the model predicts with it dispatched (lambda - s q); a
bid to buy a margin above it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from bidder.controller import ControllerOutput, MPCController, ModelLearner
from bidder.mpc import MPCError, MPCPlan
from foundation.battery import dispatch_for
from gateway.messages import Bid, MarketState, Telemetry

__all__ = ["KnownCurve", "LearnedCurve", "PriceMakerMPCController", "PriceResponse",
           "merit_price"]

log = logging.getLogger(__name__)


def merit_price(offer_price: np.ndarray, offer_mw: np.ndarray, demand_mw: float,
                cap: float, floor: float) -> float:
    """The uniform price of a stack at ``demand_mw``: the marginal offer's price (the cap
    when the stack cannot meet it, the floor at or below zero demand)."""
    if demand_mw <= 0:
        return floor
    order = np.argsort(offer_price, kind="stable")
    cum = np.cumsum(np.maximum(offer_mw[order], 0.0))
    i = int(np.searchsorted(cum, demand_mw - 1e-9))
    return float(offer_price[order][i]) if i < len(cum) else cap


class PriceResponse(Protocol):
    def slopes(self, state: MarketState) -> np.ndarray:
        """s_t >= 0 for each step of the state's forecast ($/MWh per MW)."""
        ...

    def observe(self, forecast_price_aud_per_mwh: float, dispatched_mw: float,
                clearing_price_aud_per_mwh: float) -> None:
        """One interval's outcome (a known curve ignores it)."""
        ...


@dataclass
class KnownCurve:
    offer_price_aud_per_mwh: np.ndarray
    offer_mw: np.ndarray
    window_mw: float
    """Half-width of the secant: the battery's largest power."""
    shape: object | None = None
    """A response model anchored on the price forecast (the history-anchored market's
    shape, :class:`~bidder.response.AnchoredStack`): the secant is taken on it instead of
    on the fixed stack."""

    def __post_init__(self) -> None:
        order = np.argsort(self.offer_price_aud_per_mwh, kind="stable")
        self._price = np.asarray(self.offer_price_aud_per_mwh, float)[order]
        self._cum = np.cumsum(np.maximum(np.asarray(self.offer_mw, float)[order], 0.0))

    def _prices(self, demand: np.ndarray, cap: float, floor: float) -> np.ndarray:
        """:func:`merit_price` of the stack at each demand (vectorised)."""
        i = np.searchsorted(self._cum, demand - 1e-9)
        p = np.where(i < len(self._cum), self._price[np.minimum(i, len(self._cum) - 1)], cap)
        return np.where(demand <= 0, floor, p)

    def slopes(self, state: MarketState) -> np.ndarray:
        cap, floor = state.price_cap_aud_per_mwh, state.price_floor_aud_per_mwh
        d = np.asarray(state.demand_forecast_mw, dtype=float)
        w = self.window_mw
        if self.shape is not None:
            f = np.asarray(state.price_forecast_aud_per_mwh, dtype=float)
            hi = self.shape.prices(d + w, d, cap, floor, f)  # type: ignore[attr-defined]
            lo = self.shape.prices(d - w, d, cap, floor, f)  # type: ignore[attr-defined]
        else:
            hi, lo = self._prices(d + w, cap, floor), self._prices(d - w, cap, floor)
        return np.maximum(hi - lo, 0.0) / (2 * w)

    def observe(self, forecast_price_aud_per_mwh: float, dispatched_mw: float,
                clearing_price_aud_per_mwh: float) -> None:
        pass


@dataclass
class LearnedCurve:
    """Least-squares price impact per band of the no-battery price."""

    band_edges_aud_per_mwh: tuple[float, ...] = (0.0, 30.0, 50.0, 70.0, 90.0, 120.0, 300.0)
    min_samples: int = 5
    min_mw: float = 1.0
    """Intervals where the battery moved less than this tell nothing of the slope."""
    sxy: np.ndarray = field(init=False)
    sxx: np.ndarray = field(init=False)
    n: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        k = len(self.band_edges_aud_per_mwh) + 1
        self.sxy, self.sxx, self.n = np.zeros(k), np.zeros(k), np.zeros(k, dtype=int)

    def band(self, price: float) -> int:
        return int(np.searchsorted(self.band_edges_aud_per_mwh, price, side="right"))

    def observe(self, forecast_price_aud_per_mwh: float, dispatched_mw: float,
                clearing_price_aud_per_mwh: float) -> None:
        q = dispatched_mw
        if abs(q) < self.min_mw or not math.isfinite(clearing_price_aud_per_mwh):
            return
        b = self.band(forecast_price_aud_per_mwh)
        impact = forecast_price_aud_per_mwh - clearing_price_aud_per_mwh  # = s q
        self.sxy[b] += impact * q
        self.sxx[b] += q * q
        self.n[b] += 1

    def slope(self, price: float) -> float:
        b = self.band(price)
        if self.n[b] >= self.min_samples and self.sxx[b] > 0:
            return max(self.sxy[b] / self.sxx[b], 0.0)
        if self.n.sum() >= self.min_samples and self.sxx.sum() > 0:
            return max(self.sxy.sum() / self.sxx.sum(), 0.0)
        return 0.0

    def slopes(self, state: MarketState) -> np.ndarray:
        return np.asarray([self.slope(p) for p in state.price_forecast_aud_per_mwh])


@dataclass
class PriceMakerMPCController(MPCController, ModelLearner):
    """The MPC bidder with a price response; the bid prices its planned quantity to clear."""

    response: PriceResponse | None = None
    margin_aud_per_mwh: float = 1.0
    """How far below (sell) or above (buy) the predicted price the offer is made."""
    name: str = "mpc_pm"
    _last: tuple[float, float, float] | None = None
    """(forecast price, soe before, planned MW) of the previous interval."""

    frozen: bool = False
    """Set by :meth:`freeze`: the price response stays as learned."""

    def freeze(self) -> None:
        """Stop learning the price response (held-out evaluation)."""
        self.frozen = True

    def _learn(self, state: MarketState, telemetry: Telemetry) -> None:
        if self.frozen or self._last is None or state.last_clearing_price_aud_per_mwh is None:
            return
        forecast, soe_before, _ = self._last
        # Dispatched MW from the energy the plant moved (+ discharge, - charge).
        q = dispatch_for(self.battery, telemetry.soe_mwh - soe_before, self.energy_hours)
        self.response.observe(forecast, q, state.last_clearing_price_aud_per_mwh)  # type: ignore[union-attr]

    def supervise(self, state: MarketState, telemetry: Telemetry) -> tuple[Bid | None, MPCPlan | None]:
        """The bid and its plan (also what a learner supervised by this MPC is given)."""
        assert self.response is not None
        self._learn(state, telemetry)
        forecast = np.asarray(state.price_forecast_aud_per_mwh, dtype=float)
        slope = self.response.slopes(state)
        try:
            plan = self.mpc.plan(forecast, telemetry.soe_mwh, slope)
        except MPCError as exc:
            self.failures += 1
            self._last = None
            log.warning("interval %d: no price-maker MPC bid (%s)", state.interval_id, exc)
            return None, None
        q = plan.first_power_mw
        predicted = float(forecast[0] - slope[0] * q)
        cap, floor = state.price_cap_aud_per_mwh, state.price_floor_aud_per_mwh
        if q > 0:
            price = predicted - self.margin_aud_per_mwh
        elif q < 0:
            price = predicted + self.margin_aud_per_mwh
        else:
            price = float(forecast[0])
        price = min(max(price, floor), cap)
        self._last = (float(forecast[0]), telemetry.soe_mwh, q)
        bid = Bid(agent_id=self.agent_id, interval_id=state.interval_id,
                  price_aud_per_mwh=price, power_mw=q)
        return bid, plan

    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput:
        bid, _ = self.supervise(state, telemetry)
        return ControllerOutput(proposed=bid, supervisor=bid)
