"""The exact price-maker MPC bidding as the NEM takes it: an offer curve in ten bands
whose prices are fixed for the trading day, its availabilities rebid each interval.

At the first interval of each trading day the bands' prices are set from the day's
price forecast (:func:`day_prices`): the floor (generation: sell whatever the price) or
the cap (load: buy whatever the price), then nine prices spread over the range of the
forecast. Every interval, the plan's first step ``q`` (:mod:`bidder.dp_mpc`) is split into
ten equal slices and each slice priced at the value of the energy it moves, by the
plan's value of the state of energy after the interval (the storage operator's
opportunity cost) and put in a band (``placement``, :attr:`MPCConfig.band_placement`):

- ``value`` (the default): the cheapest band priced at or above the slice's value (a
  sale; the dearest at or below it, a purchase): energy moves only where the price pays
  for it, at the cost of slices that a coarse band set prices above the predicted price;
- ``nearest``: among the bands worth it, one that clears at the predicted price; if none,
  the one nearest the predicted price that clears (possibly the floor's or the cap's,
  which move the slice whatever the price).

The maximum availability is ``q``: the price-maker still withholds what would push the
price against it; the curve decides how much of ``q`` is worth moving at the price that
comes.

Each bid after the day's first carries the reason the NEM asks of a rebid: the plan that
changed it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from bidder.controller import ControllerOutput, LearnedCurve, ModelLearner
from bidder.dp_mpc import DPMPCController
from foundation.bands import N_BANDS, trading_day
from gateway.messages import BandBid, Bid, MarketState, Telemetry

__all__ = ["BandedDPMPC", "day_prices"]

_TICK = 0.01
"""The smallest step between two band prices ($/MWh): bands must strictly increase."""


def day_prices(forecast_aud_per_mwh: np.ndarray, floor: float, cap: float,
               side: str) -> tuple[float, ...]:
    """Ten strictly increasing band prices for a trading day: the floor (generation) or
    the cap (load) as the band that always clears, and nine prices evenly spread over the
    forecast's range (in cents)."""
    lo, hi = float(np.min(forecast_aud_per_mwh)), float(np.max(forecast_aud_per_mwh))
    lo, hi = max(lo, floor + _TICK), min(hi, cap - _TICK * N_BANDS)
    hi = max(hi, lo + _TICK * N_BANDS)
    spread = [round(x, 2) for x in np.linspace(lo, hi, N_BANDS - 1)]
    for i in range(1, len(spread)):  # keep them strictly increasing after rounding
        spread[i] = max(spread[i], round(spread[i - 1] + _TICK, 2))
    if side == "generation":
        return (float(floor), *map(float, spread))
    return (*map(float, spread), float(cap))


@dataclass
class BandedDPMPC(ModelLearner):
    """The exact MPC (``inner``) whose offer is a curve in the trading day's bands."""

    inner: DPMPCController
    name: str = "mpc_dp_bands"
    slices: int = N_BANDS
    placement: Literal["value", "nearest"] = "value"
    """:attr:`foundation.config.MPCConfig.band_placement`."""
    _day: str | None = field(default=None, init=False)
    _gen_prices: tuple[float, ...] = field(default=(), init=False)
    _load_prices: tuple[float, ...] = field(default=(), init=False)

    def __getattr__(self, item: str):
        # The inner MPC's attributes (its plan, its battery) read through this one.
        if item == "inner":
            raise AttributeError(item)
        return getattr(self.inner, item)

    # Its learning, its learned curve and its summary are the inner MPC's.
    def freeze(self) -> None:
        self.inner.freeze()

    def learned_curve(self) -> LearnedCurve | None:
        return self.inner.learned_curve()

    def summary(self) -> dict[str, object]:
        return self.inner.summary()

    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput:
        pair, plan = self.inner.supervise(state, telemetry)
        day = trading_day(state.interval_end)
        floor, cap = state.price_floor_aud_per_mwh, state.price_cap_aud_per_mwh
        first_of_day = day != self._day
        if first_of_day:
            steps = max(1, min(len(state.price_forecast_aud_per_mwh), state.steps_per_day))
            forecast = np.asarray(state.price_forecast_aud_per_mwh[:steps], float)
            self._day = day
            self._gen_prices = day_prices(forecast, floor, cap, "generation")
            self._load_prices = day_prices(forecast, floor, cap, "load")
        assert pair is not None
        q = pair.power_mw
        gen, load = [0.0] * N_BANDS, [0.0] * N_BANDS
        if q != 0.0:
            predicted = plan.predicted_price_aud_per_mwh
            margin = self.inner.margin_aud_per_mwh
            values = self._slice_values(plan, telemetry.soe_mwh, q)
            sell = q > 0
            prices, bands = (self._gen_prices, gen) if sell else (self._load_prices, load)
            limit = predicted - margin if sell else predicted + margin
            for v in values:
                i = self._band_for(prices, v, limit, sell)
                if i is not None:
                    bands[i] += abs(q) / self.slices
        reason = "" if first_of_day else (
            f"{state.interval_end} plan: {q:+.1f} MW at a predicted "
            f"{plan.predicted_price_aud_per_mwh:.2f} $/MWh, state of energy "
            f"{telemetry.soe_mwh:.1f} MWh")
        bands = BandBid(trading_day=day, generation_price_aud_per_mwh=self._gen_prices,
                        generation_mw=tuple(gen), max_generation_mw=max(q, 0.0),
                        load_price_aud_per_mwh=self._load_prices, load_mw=tuple(load),
                        max_load_mw=max(-q, 0.0), rebid_reason=reason)
        bid = Bid(agent_id=pair.agent_id, interval_id=pair.interval_id,
                  price_aud_per_mwh=pair.price_aud_per_mwh, power_mw=q, bands=bands)
        return ControllerOutput(proposed=bid, supervisor=bid,
                                predicted_price_aud_per_mwh=plan.predicted_price_aud_per_mwh)

    def _band_for(self, prices: tuple[float, ...], value: float, limit: float,
                  sell: bool) -> int | None:
        """The band of one slice (None: no band is worth it). A sale is worth it in a band
        priced at or above the slice's value, a purchase at or below; ``value`` takes the
        cheapest such band for a sale, the dearest for a purchase. ``nearest`` takes, among
        those, one that clears at the predicted price (at or below ``limit`` for a sale, at
        or above for a purchase), else the band nearest ``limit`` that clears."""
        def beyond(p: float, x: float) -> bool:  # p on the far side of x from the buyer
            return p >= x if sell else p <= x

        pick, fallback = (min, max) if sell else (max, min)
        worth = [i for i in range(N_BANDS) if beyond(prices[i], value)]
        if self.placement == "nearest":
            clears = [i for i in range(N_BANDS) if beyond(limit, prices[i])]
            both = [i for i in worth if i in clears]
            return pick(both) if both else fallback(clears) if clears else None
        return pick(worth) if worth else None

    def _slice_values(self, plan, soe_mwh: float, q: float) -> list[float]:
        """Each slice's value ($/MWh): what the energy it moves is worth to the plan,
        by the value of the state of energy after the interval."""
        steps = np.linspace(0.0, q, self.slices + 1)
        after = self.inner.planner.soe_after(soe_mwh, steps)
        v = np.interp(after, plan.grid_mwh, plan.value_next_aud)
        slice_mw = q / self.slices
        hours = self.inner.interval_hours
        return [float(v[k - 1] - v[k]) / (slice_mw * hours) for k in range(1, self.slices + 1)]
