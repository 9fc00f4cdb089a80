"""The in-process environment: market and battery plant behind the gymnasium API.

One step is one market interval. The action is the battery's bid ``[price $/MWh, power
MW]`` (+ generate, - charge); the market clears it with the other players' offers, the
plant follows the dispatch, and the reward is the realised revenue: clearing price x
dispatched MW x interval hours (AUD).

Observation (float32), the paper's state: ``[price forecast of this interval $/MWh,
last clearing price $/MWh, state of energy MWh, step of day, demand forecast MW]``.

Like a market operator, the environment validates each bid before clearing: a bid that
is not finite, lies outside the floor or cap, exceeds the registered power, or that the
plant could not follow if fully dispatched is rejected (treated as no bid, the reason in
``info["rejected"]``). The bidder's shield should make this never happen; the check is
the market's own, not a copy of it. A NEM band bid (``Bid.bands``) is checked against
:mod:`foundation.bands`'s rules (the trading day's too: its prices fixed, a rebid's
reason), and the plant must be able to follow the whole of either side. The typed
entry points (:meth:`MarketEnv.market_state`,
:meth:`MarketEnv.telemetry`, :meth:`MarketEnv.step_bid`) carry the same messages as the
services.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from foundation.bands import BandBook, most_bought, most_sold
from gateway.messages import Bid, MarketState, Telemetry
from market_emulator.clearing import ClearingResult, clear, clear_bands
from market_emulator.dataset import DEMAND_RANGE_MW
from market_emulator.plant import BatteryPlant
from market_emulator.scenario import Scenario

__all__ = ["IntervalOutcome", "MarketEnv"]


@dataclass(frozen=True)
class IntervalOutcome:
    """Everything one interval produced (the row of ``intervals.csv`` and more)."""

    interval_id: int
    interval_end: np.datetime64
    demand_mw: float
    forecast_price_aud_per_mwh: float
    """The interval's price as forecast at bid time (the market's published forecast)."""
    no_battery_price_aud_per_mwh: float
    """The price the interval would have cleared at without the battery."""
    bid: Bid | None
    """The bid the market cleared (None: no bid, or rejected)."""
    rejected: str | None
    clearing: ClearingResult
    soe_mwh: float
    """State of energy after the interval."""
    revenue_aud: float


class MarketEnv(gym.Env):
    """A single-battery market over one scenario's span."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, scenario: Scenario, *, market_id: str = "emulated", agent_id: str = "battery"):
        self.scenario = scenario
        self.market_id = market_id
        self.agent_id = agent_id
        self.battery = scenario.config.battery
        b = self.battery
        cap_max = float(scenario.cap_aud_per_mwh.max())
        floor_min = float(scenario.floor_aud_per_mwh.min())
        self.observation_space = gym.spaces.Box(
            low=np.array([floor_min, floor_min, b.soe_min_mwh, 0, DEMAND_RANGE_MW[0]], np.float32),
            high=np.array([cap_max, cap_max, b.energy_capacity_mwh, scenario.steps_per_day - 1,
                           DEMAND_RANGE_MW[1]], np.float32),
            dtype=np.float32,
        )
        self.action_space = gym.spaces.Box(
            low=np.array([floor_min, -b.max_charge_mw], np.float32),
            high=np.array([cap_max, b.max_discharge_mw], np.float32),
            dtype=np.float32,
        )
        self._t = 0
        self._last_price: float | None = None
        self._plant = self._new_plant()
        self._book = BandBook()
        """The battery's standing band bid in the trading day."""

    def _new_plant(self) -> BatteryPlant:
        return BatteryPlant.from_config(self.battery, self.scenario.energy_hours,
                                        clip_soe=self.scenario.faithful)

    # ----------------------------------------------------------------- typed API
    @property
    def plant(self) -> BatteryPlant:
        """The plant (read it; only :meth:`step_bid` changes it)."""
        return self._plant

    @property
    def interval_id(self) -> int:
        return self._t

    @property
    def done(self) -> bool:
        return self._t >= self.scenario.n_intervals

    def market_state(self) -> MarketState:
        s, t = self.scenario, self._t
        price, demand, source = s.forecasts(t)
        return MarketState(
            market_id=self.market_id,
            interval_id=t,
            interval_end=str(np.datetime_as_string(s.interval_end[t], unit="s")),
            interval_hours=s.interval_hours,
            step_of_day=int(s.step_of_day[t]),
            steps_per_day=s.steps_per_day,
            price_forecast_aud_per_mwh=tuple(price.tolist()),
            demand_forecast_mw=tuple(demand.tolist()),
            last_clearing_price_aud_per_mwh=self._last_price,
            price_cap_aud_per_mwh=float(s.cap_aud_per_mwh[t]),
            price_floor_aud_per_mwh=float(s.floor_aud_per_mwh[t]),
            forecast_source=source,
        )

    def telemetry(self) -> Telemetry:
        b = self.battery
        return Telemetry(agent_id=self.agent_id, interval_id=self._t - 1,
                         soe_mwh=self._plant.soe_mwh, soe_min_mwh=b.soe_min_mwh,
                         soe_max_mwh=b.energy_capacity_mwh, max_discharge_mw=b.max_discharge_mw,
                         max_charge_mw=b.max_charge_mw)

    def _reject_reason(self, bid: Bid, soe_mwh: float | None = None) -> str | None:
        """Why the market refuses ``bid`` (the plant's limits from ``soe_mwh`` when given)."""
        s, t = self.scenario, self._t
        if bid.interval_id != t:
            return f"bid for interval {bid.interval_id}, the market is at {t}"
        if not (math.isfinite(bid.price_aud_per_mwh) and math.isfinite(bid.power_mw)):
            return "bid price or power is not finite"
        cap, floor = s.cap_aud_per_mwh[t], s.floor_aud_per_mwh[t]
        if not floor <= bid.price_aud_per_mwh <= cap:
            return f"bid price {bid.price_aud_per_mwh} outside [{floor}, {cap}]"
        if bid.bands is not None:
            return self._band_reason(bid, soe_mwh)
        return self._plant.check(bid.power_mw, soe_mwh)

    def _band_reason(self, bid: Bid, soe_mwh: float | None) -> str | None:
        s, t, b = self.scenario, self._t, bid.bands
        assert b is not None
        if s.faithful:
            return "band bids: the faithful accounting (the authors' code) takes one pair"
        why = self._book.check(b, str(np.datetime_as_string(s.interval_end[t], unit="s")),
                               floor_aud_per_mwh=float(s.floor_aud_per_mwh[t]),
                               cap_aud_per_mwh=float(s.cap_aud_per_mwh[t]),
                               battery=self.battery,
                               load_rule=s.config.market.battery_load_rule)
        if why is not None:
            return f"{why.kind}: {why.reason}"
        return (self._plant.check(most_sold(b), soe_mwh)
                or self._plant.check(-most_bought(b), soe_mwh))

    def _clear(self, bid: Bid | None) -> ClearingResult:
        """The interval cleared with a valid bid (None: without the battery)."""
        s, t = self.scenario, self._t
        limits = dict(cap_aud_per_mwh=float(s.cap_aud_per_mwh[t]),
                      floor_aud_per_mwh=float(s.floor_aud_per_mwh[t]),
                      load_rule=s.config.market.battery_load_rule)
        if bid is not None and bid.bands is not None:
            return clear_bands(*s.stack(t), s.served_mw(t), bands=bid.bands, **limits)
        return clear(*s.stack(t), s.served_mw(t),
                     bid_price_aud_per_mwh=bid.price_aud_per_mwh if bid else None,
                     bid_power_mw=bid.power_mw if bid else 0.0,
                     replace_last_offer=s.faithful, **limits)

    def preview(self, bid: Bid | None, soe_mwh: float | None = None) -> tuple[float, float]:
        """What the current interval would do with ``bid`` alone, the plant untouched:
        ``(dispatched MW, revenue AUD)`` (a rejected bid: nothing). The counterfactual a
        learner is compared with; the market's own rules, as :meth:`step_bid`, the
        battery's limits from ``soe_mwh`` when given (a shadow trajectory's state; one
        outside the battery's limits: nothing)."""
        if (self.done or bid is None or self._reject_reason(bid, soe_mwh) is not None
                or (bid.power_mw == 0 and bid.bands is None)):
            return 0.0, 0.0
        r = self._clear(bid)
        return (r.battery_dispatch_mw,
                r.price_aud_per_mwh * r.battery_dispatch_mw * self.scenario.interval_hours)

    def shadow(self, bid: Bid) -> tuple[float, float] | None:
        """The shadow request a bid carries (``BidInfo.shadow_*``), cleared alone: ``(MW,
        AUD)``; None when the bid carries none."""
        info = bid.info
        if info is None or info.shadow_power_mw is None or info.shadow_price_aud_per_mwh is None:
            return None
        return self.preview(Bid(agent_id=bid.agent_id, interval_id=bid.interval_id,
                                price_aud_per_mwh=info.shadow_price_aud_per_mwh,
                                power_mw=info.shadow_power_mw, bands=info.shadow_bands),
                            soe_mwh=info.shadow_soe_mwh)

    def resume_at(self, interval_id: int, soe_mwh: float, last_price_aud_per_mwh: float | None
                  ) -> None:
        """Continue a run from its journal: at ``interval_id`` with the plant's state of
        energy after the interval before (the scenario's forecasts depend on the interval
        alone, so nothing else carries over; the faithful accounting's clip counters
        restart at zero)."""
        if not 0 <= interval_id <= self.scenario.n_intervals:
            raise ValueError(f"cannot resume at interval {interval_id}: the run has "
                             f"{self.scenario.n_intervals}")
        self._t = interval_id
        self._plant.soe_mwh = float(soe_mwh)
        self._last_price = last_price_aud_per_mwh

    def step_bid(self, bid: Bid | None) -> IntervalOutcome:
        """Clear interval ``interval_id`` with ``bid`` and advance."""
        if self.done:
            raise RuntimeError("the episode is over: call reset()")
        s, t = self.scenario, self._t
        rejected = self._reject_reason(bid) if bid is not None else None
        applied = (bid if rejected is None and bid is not None
                   and (bid.power_mw != 0.0 or bid.bands is not None) else None)
        result = self._clear(applied)
        if applied is not None and applied.bands is not None:
            self._book.count(applied.bands)
        soe = self._plant.apply(result.battery_dispatch_mw)
        revenue = result.price_aud_per_mwh * result.battery_dispatch_mw * s.interval_hours
        outcome = IntervalOutcome(
            interval_id=t, interval_end=s.interval_end[t], demand_mw=float(s.demand_mw[t]),
            forecast_price_aud_per_mwh=float(s.forecasts(t)[0][0]),
            no_battery_price_aud_per_mwh=float(s.no_battery_price_aud_per_mwh[t]),
            bid=bid if rejected is None else None, rejected=rejected, clearing=result,
            soe_mwh=soe, revenue_aud=revenue,
        )
        self._last_price = result.price_aud_per_mwh
        self._t += 1
        return outcome

    # ----------------------------------------------------------------- gymnasium
    def _observation(self) -> np.ndarray:
        s = self.scenario
        t = min(self._t, s.n_intervals - 1)  # terminal observation repeats the last interval
        price, demand, _ = s.forecasts(t)
        forecast = float(price[0])
        last = self._last_price if self._last_price is not None else forecast
        obs = np.array([forecast, last, self._plant.soe_mwh, s.step_of_day[t],
                        demand[0]], dtype=np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._t = 0
        self._last_price = None
        self._plant = self._new_plant()
        self._book = BandBook()
        return self._observation(), {"interval_id": 0}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f"action must be [price, power], got shape {a.shape}")
        bid = Bid(agent_id=self.agent_id, interval_id=self._t,
                  price_aud_per_mwh=float(a[0]), power_mw=float(a[1]))
        out = self.step_bid(bid)
        info = {
            "interval_id": out.interval_id,
            "clearing_price_aud_per_mwh": out.clearing.price_aud_per_mwh,
            "dispatched_power_mw": out.clearing.battery_dispatch_mw,
            "soe_mwh": out.soe_mwh,
            "rejected": out.rejected or "",
        }
        return self._observation(), float(out.revenue_aud), self.done, False, info
