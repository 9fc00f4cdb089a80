"""The feed's shadow market, without the network: one battery on AEMO's published prices.

What the feed adapter does each interval, as a pure object, so that the adapter
(:class:`~market_emulator.feed_service.FeedService`, over Zenoh) and the in-process replay
(:mod:`pricemaker.replay`) are the same market, bit for bit:

- :meth:`ShadowMarket.open` makes interval ``t``'s MarketState (the forecast from the
  stream so far, the floor and cap in force, the step of the day) and the Telemetry of the
  shadow plant;
- :meth:`ShadowMarket.settle` settles the bid at the published price
  (:func:`~market_emulator.feed.shadow_settle`, by the config's battery load rule: the one
  the emulator clears with), moves the plant, and gives the row of ``intervals.csv``.

The load rule. ``market.battery_load_rule`` is one rule for the emulator and the feed:
``demand_bid`` (the NEM's: a charge bid buys where the price is at or below its bid
price) or ``add_to_demand`` (the paper's: the charging MW are added to the demand and
always served, whatever the bid price says). A controller planning under one rule bids
for it, so settling its bids by the other would clear nothing it meant to buy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np

from foundation.bands import (
    check_bands,
    generation_steps,
    load_steps,
    most_bought,
    most_sold,
)
from foundation.config import ScenarioConfig
from foundation.feasibility import check_bid
from foundation.price_limits import nem_price_limits
from foundation.records import risk_of
from gateway.messages import Bid, MarketState, Telemetry
from foundation.stack import anchor, other_offers, sorted_shape
from market_emulator.feed import FeedInterval, ShadowResult, shadow_settle
from market_emulator.forecast import Forecaster, make_forecaster
from market_emulator.plant import BatteryPlant
from market_emulator.predispatch import PredispatchBook, PredispatchForecaster

__all__ = ["COLUMNS", "Settled", "ShadowMarket", "bands_summary", "record_figures",
           "trader_line"]

COLUMNS = ("interval_id", "interval_end", "price_aud_per_mwh", "demand_mw", "estimated",
           "forecast_source", "forecast_price_aud_per_mwh", "controller",
           "bid_price_aud_per_mwh", "bid_power_mw", "bid_bands",
           "shadow_dispatched_power_mw", "shadow_settlement_price_aud_per_mwh",
           "shadow_revenue_aud", "soe_mwh", "shield_fired", "reason", "source")
"""``intervals.csv`` of a feed run and of its in-process replay (docs/feed.md)."""


@dataclass(frozen=True)
class Settled:
    """One interval settled in shadow."""

    result: ShadowResult
    """The bid's settlement (0 MW: not dispatched, ``reason`` says why)."""
    reason: str
    """Why nothing was dispatched ("" when something was)."""
    other: ShadowResult | None
    """A learner's shadow request settled by the same rule (never applied); None: none."""
    broke_limit: bool
    """The applied bid broke a battery limit after the shield (the market's own check)."""
    row: dict[str, object]
    """The ``intervals.csv`` row (:data:`COLUMNS`)."""
    refused: str | None = None
    """Why the plant or the price limits refused the bid (None: they did not)."""
    warning: str = ""
    """Said once the bids have cleared nothing for ``feed.uncleared_warning_hours`` in a
    row (and again after as long again)."""


def bands_summary(bid: Bid | None) -> str:
    """A band bid in one field: ``price:MW`` of each band with MW (capped by the
    maximum), generation in dispatch order then load (``g`` / ``l``), e.g.
    ``g 120:50 300:250 | l -10:300``; "" for a single pair."""
    if bid is None or bid.bands is None:
        return ""

    def side(steps) -> str:
        return " ".join(f"{p:g}:{q:g}" for p, q in steps if q > 0)

    return f"g {side(generation_steps(bid.bands))} | l {side(load_steps(bid.bands))}"


def trader_line(row: dict[str, object], revenue_aud: float, warning: str = "") -> str:
    """One settled interval as a trader reads it: the interval's end (NEM time), the
    published price and what was forecast for it, the bid (a band bid: its bands with
    MW), the shadow dispatch, the state of energy after, the running shadow revenue, and
    why nothing cleared or a warning."""
    bid = ("no bid" if row["bid_price_aud_per_mwh"] == "" else
           f"bid {float(row['bid_power_mw']):+7.1f} MW @ "
           f"{float(row['bid_price_aud_per_mwh']):9.2f}")
    if row.get("bid_bands"):
        bid += f" [{row['bid_bands']}]"
    note = (f"WARNING: {warning.split(' (to ')[0]}" if warning else
            str(row.get("reason") or ""))
    return (f"{str(row['interval_end']).replace('T', ' ')[:16]}  price "
            f"{float(row['price_aud_per_mwh']):9.2f}  forecast "
            f"{float(row['forecast_price_aud_per_mwh']):9.2f}  {bid}  dispatched "
            f"{float(row['shadow_dispatched_power_mw']):+7.1f} MW  SoE "
            f"{float(row['soe_mwh']):7.1f} MWh  revenue {revenue_aud:12,.0f} $"
            + (f"  ({note})" if note else ""))


def record_figures(rows: list[dict[str, object]], market: "ShadowMarket"
                   ) -> dict[str, object]:
    """What ``summary.json`` says of a run's rows (``intervals.csv``, read back or in
    memory): the risk block (:func:`foundation.records.risk_of`, on the published price
    and the shadow dispatch), the forecast's error on the interval it forecast next, and
    the price impact the settlement assumed."""
    if not rows:
        return {"risk": {}, "forecast_error": {}, "price_impact": market.impact_statement()}
    ends = [str(r["interval_end"]) for r in rows]
    price = np.array([float(r["price_aud_per_mwh"]) for r in rows])
    fc = np.array([float(r["forecast_price_aud_per_mwh"]) for r in rows])
    caps = [market.limits(datetime.fromisoformat(e))[1] for e in ends]
    error = np.abs(fc - price)
    top = price >= np.quantile(price, 0.99)
    return {
        "risk": risk_of(ends, [float(r["shadow_revenue_aud"]) for r in rows], price,
                        [float(r["shadow_dispatched_power_mw"]) for r in rows], market.hours,
                        caps),
        "forecast_error": {
            "method": market.config.feed.forecast,
            "mae_next_aud_per_mwh": float(error.mean()),
            "mae_next_top_1pct_aud_per_mwh": float(error[top].mean()),
            "intervals": len(rows),
            "note": "the forecast the MarketState carried for the interval it was made for "
                    "(the next), against the published price; top 1 %: the intervals "
                    "with the run's highest 1 % of prices"},
        "price_impact": market.impact_statement(),
    }


class ShadowMarket:
    """The market one battery meets on the feed: published prices, a forecast from them,
    a shadow plant, settlement as a price-taker (with an optional estimated impact)."""

    def __init__(self, config: ScenarioConfig, *, market_id: str, agent_id: str,
                 epoch: str) -> None:
        self.config = config
        self.market_id, self.agent_id, self.epoch = market_id, agent_id, epoch
        self.resolution_min = config.data.resolution_min
        self.hours = self.resolution_min / 60.0
        self.step = timedelta(minutes=self.resolution_min)
        self.steps_per_day = 24 * 60 // self.resolution_min
        self.plant = BatteryPlant.from_config(config.battery, self.hours)
        self.revenue_aud = 0.0
        self._price_limits = nem_price_limits()
        self.last_price: float | None = None
        """The last settled interval's price as the battery met it (its settlement price:
        the published one moved by the estimated impact of its own dispatch): the
        MarketState's last clearing price, from which a price-maker learns its impact.
        None before the first settlement (the published price is used)."""
        self.uncleared_run = 0
        """Intervals in a row whose bid offered MW and cleared none."""
        self.uncleared_longest = 0
        self.uncleared_warnings = 0
        self.uncleared_warn_after = max(1, math.ceil(
            config.feed.uncleared_warning_hours * 60 / self.resolution_min))
        self._shape = (sorted_shape(*other_offers(config))
                       if config.feed.demand == "shape" else None)
        """The fleet shape (sorted prices, cumulative MW) ``feed.demand: shape`` reads."""
        self.demand = self.served_mw if self._shape is not None else None
        """How each interval's demand (and a pre-dispatch run's demand forecast) is made
        from its price (None: AEMO's reported)."""

    def forecaster(self, first_end: datetime, book: PredispatchBook | None = None
                   ) -> Forecaster:
        """The configured forecaster (``feed.forecast``), its interval 0 ending at
        ``first_end``; ``predispatch`` reads ``book`` (the runs received) and falls back
        to ``feed.forecast_fallback``."""
        f = self.config.feed
        first_start = first_end - self.step
        if f.forecast != "predispatch":
            return make_forecaster(f.forecast, self.steps_per_day,
                                   weekday_of_first=first_start.weekday())
        if book is None:
            raise ValueError("feed.forecast: predispatch needs the pre-dispatch reports")
        return PredispatchForecaster(
            book, make_forecaster(f.forecast_fallback, self.steps_per_day,
                                  weekday_of_first=first_start.weekday()),
            end_of=lambda t: first_end + t * self.step, step=self.step,
            max_age=timedelta(minutes=f.predispatch_max_age_min),
            demand_of_price=self.demand)

    def served_mw(self, price_aud_per_mwh: float | np.ndarray) -> np.ndarray:
        """``feed.demand: shape``: the MW the fleet shape serves at each price."""
        assert self._shape is not None
        return anchor(*self._shape, price_aud_per_mwh)[0]

    def limits(self, end: datetime) -> tuple[float, float]:
        """(floor, cap) in force for the interval ending ``end``."""
        start = np.datetime64(end - self.step, "m")
        return (float(self._price_limits.floor_for(start)),
                float(self._price_limits.cap_for(start)))

    def step_of_day(self, end: datetime) -> int:
        """0 for the interval ending at 00:00 + one interval (as the emulator counts)."""
        start = end - self.step
        return (start.hour * 60 + start.minute) // self.resolution_min

    def telemetry(self, t_applied: int) -> Telemetry:
        b = self.config.battery
        return Telemetry(agent_id=self.agent_id, interval_id=t_applied,
                         soe_mwh=self.plant.soe_mwh, soe_min_mwh=b.soe_min_mwh,
                         soe_max_mwh=b.energy_capacity_mwh, max_discharge_mw=b.max_discharge_mw,
                         max_charge_mw=b.max_charge_mw, epoch=self.epoch)

    def open(self, t: int, end: datetime, fc: Forecaster, *,
             gate_closure_unix_s: float | None = None) -> tuple[MarketState, Telemetry]:
        """Interval ``t``'s MarketState (the forecast made from the stream so far) and the
        plant's Telemetry after interval ``t - 1``."""
        p_fc, d_fc, how = fc.forecast(t, self.config.mpc.horizon)
        floor, cap = self.limits(end)
        st = MarketState(
            market_id=self.market_id, interval_id=t, interval_end=end.isoformat(),
            interval_hours=self.hours, step_of_day=self.step_of_day(end),
            steps_per_day=self.steps_per_day,
            price_forecast_aud_per_mwh=tuple(p_fc.tolist()),
            demand_forecast_mw=tuple(d_fc.tolist()),
            last_clearing_price_aud_per_mwh=(fc.history.price[-1] if self.last_price is None
                                             else self.last_price),
            price_cap_aud_per_mwh=cap, price_floor_aud_per_mwh=floor,
            epoch=self.epoch, forecast_source=how, gate_closure_unix_s=gate_closure_unix_s)
        return st, self.telemetry(t - 1)

    def _settle(self, it: FeedInterval, price: float | None, power_mw: float,
                bands=None) -> ShadowResult:
        floor, cap = self.limits(it.interval_end)
        return shadow_settle(it.price_aud_per_mwh, price, power_mw, self.hours,
                             impact_aud_per_mwh_per_mw=self.config.feed.impact_aud_per_mwh_per_mw,
                             floor_aud_per_mwh=floor, cap_aud_per_mwh=cap, bands=bands,
                             load_rule=self.config.market.battery_load_rule)

    def _refusal(self, it: FeedInterval, power_mw: float, price: float,
                 soe_mwh: float | None = None) -> str | None:
        """Why the plant (from ``soe_mwh`` when given: a shadow trajectory's state) or the
        price limits refuse a bid (None: they do not)."""
        floor, cap = self.limits(it.interval_end)
        problem = self.plant.check(power_mw, soe_mwh)
        if problem is None and not floor <= price <= cap:
            problem = f"bid price {price} outside [{floor}, {cap}]"
        return problem

    def settle(self, st: MarketState, tel: Telemetry, bid: Bid | None,
               it: FeedInterval, t: int) -> Settled:
        """Interval ``t`` settled at its published price; the plant follows."""
        offer = None if bid is None or bid.abstain else bid
        after = check_bid(self.config.battery, self.hours, offer, st, tel)
        other = None  # a learner's shadow request, settled before the plant moves
        info = bid.info if bid is not None else None
        if info is not None and info.shadow_power_mw is not None and \
                info.shadow_price_aud_per_mwh is not None:
            bands = info.shadow_bands
            refused = self._refusal(it, info.shadow_power_mw, info.shadow_price_aud_per_mwh,
                                    info.shadow_soe_mwh)
            if bands is not None and refused is None:  # a bid's own rules, as the gate's
                price = info.shadow_price_aud_per_mwh
                floor, cap = self.limits(it.interval_end)
                b = self.config.battery
                why = check_bands(bands, floor_aud_per_mwh=floor, cap_aud_per_mwh=cap,
                                  max_discharge_mw=b.max_discharge_mw,
                                  max_charge_mw=b.max_charge_mw,
                                  load_rule=self.config.market.battery_load_rule)
                refused = (f"{why.kind}: {why.reason}" if why is not None else
                           self._refusal(it, most_sold(bands), price, info.shadow_soe_mwh)
                           or self._refusal(it, -most_bought(bands), price,
                                            info.shadow_soe_mwh))
            other = (self._settle(it, None, 0.0) if refused is not None else
                     self._settle(it, info.shadow_price_aud_per_mwh, info.shadow_power_mw,
                                  bands))
        refused = None if offer is None else self._refusal(it, offer.power_mw,
                                                           offer.price_aud_per_mwh)
        if offer is None or refused is not None:
            res = self._settle(it, None, 0.0)
        else:
            res = self._settle(it, offer.price_aud_per_mwh, offer.power_mw, offer.bands)
        self.plant.apply(res.dispatched_power_mw)
        self.revenue_aud += res.revenue_aud
        self.last_price = res.settlement_price_aud_per_mwh
        reason = "no bid" if bid is None else "abstained" if bid.abstain else \
            refused or res.reason
        reason = reason if res.dispatched_power_mw == 0.0 else ""
        row = {
            "interval_id": t, "interval_end": it.interval_end.isoformat(),
            "price_aud_per_mwh": it.price_aud_per_mwh, "demand_mw": it.demand_mw,
            "estimated": int(it.estimated), "forecast_source": st.forecast_source,
            "forecast_price_aud_per_mwh": st.price_forecast_aud_per_mwh[0],
            "controller": (info.controller if info is not None else ""),
            "bid_price_aud_per_mwh": offer.price_aud_per_mwh if offer else "",
            "bid_power_mw": offer.power_mw if offer else 0.0,
            "bid_bands": bands_summary(offer),
            "shadow_dispatched_power_mw": res.dispatched_power_mw,
            "shadow_settlement_price_aud_per_mwh": res.settlement_price_aud_per_mwh,
            "shadow_revenue_aud": res.revenue_aud, "soe_mwh": self.plant.soe_mwh,
            "shield_fired": int(bool(info and info.shield_fired)),
            "reason": reason, "source": it.source}
        return Settled(res, reason, other, after.any, row, refused,
                       self._count_uncleared(offer, res, it, reason))

    def _count_uncleared(self, offer: Bid | None, res: ShadowResult, it: FeedInterval,
                         reason: str) -> str:
        """The run of intervals whose bid meant to move MW (its intended point, for a band
        bid) and cleared none; a warning each time it reaches a multiple of
        ``uncleared_warn_after``."""
        if offer is None or offer.power_mw == 0.0 or res.dispatched_power_mw != 0.0:
            self.uncleared_run = 0
            return ""
        self.uncleared_run += 1
        self.uncleared_longest = max(self.uncleared_longest, self.uncleared_run)
        if self.uncleared_run % self.uncleared_warn_after:
            return ""
        self.uncleared_warnings += 1
        rule = self.config.market.battery_load_rule
        return (f"the bids have cleared nothing for {self.uncleared_run} intervals in a row "
                f"(to {it.interval_end.isoformat()}; the last: {offer.power_mw:+g} MW at "
                f"{offer.price_aud_per_mwh:g} $/MWh, {reason}) although a price-taker "
                f"offering those MW would have cleared: are the bids priced where this "
                f"market goes, and planned for its load rule ({rule})?")

    def impact_statement(self) -> dict[str, object]:
        """The price impact the settlement assumes, said plainly (0 is a choice too)."""
        k = self.config.feed.impact_aud_per_mwh_per_mw
        b = self.config.battery
        return {
            "impact_aud_per_mwh_per_mw": k,
            "at_full_discharge_aud_per_mwh": -k * b.max_discharge_mw if k else 0.0,
            "at_full_charge_aud_per_mwh": k * b.max_charge_mw,
            "note": ("price-taker: settled at the published price as if the battery "
                     "moved it by nothing (a 300 MW battery moves SA1's price by about "
                     "20 $/MWh; docs/history.md; set feed.impact_aud_per_mwh_per_mw)"
                     if k == 0 else
                     "each MW sold lowers (bought raises) the settlement price by this "
                     "much, within the floor and cap; the dispatch is still decided at "
                     "the published price")}

    def uncleared(self) -> dict[str, int]:
        """``summary.json``'s ``uncleared`` block."""
        return {"warn_after_intervals": self.uncleared_warn_after,
                "warnings": self.uncleared_warnings,
                "longest_run_intervals": self.uncleared_longest,
                "current_run_intervals": self.uncleared_run}
