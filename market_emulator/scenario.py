"""A scenario made concrete: the config joined with its data, ready to simulate.

The run spans ``data.start`` to ``data.end`` (interval ends, inclusive). Rows past the
end, up to the MPC horizon, are kept as *look-ahead* so the last intervals' forecasts
cover a full horizon where the data has them (the paper's span ends 2018-10-01; the
shipped data runs to 2018-11-01).

The forecast of the paper is perfect foresight of the no-battery clearing price: the
other players' stack cleared against the demand alone, computed here once for every row
by one vectorised :func:`~market_emulator.clearing.merit_order`. Any other
``mpc.forecast`` is known at bid time (:mod:`market_emulator.forecast`): run over the
no-battery price and the demand, it sees only the intervals before the one it forecasts,
starting from the data before ``data.start`` (up to 60 days) as its history.

The other players: ``fixed`` offers or the region's ``fleet``, the same stack every
interval, serving the demand; or ``history`` (:mod:`foundation.stack`): the
fleet's shape anchored every interval on AEMO's real price, so that the no-battery price
is the RRP, serving the MW ``market_demand_mw`` where the shape meets it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from foundation.config import ScenarioConfig
from foundation.stack import anchor, other_offers, sorted_shape
from market_emulator.clearing import merit_order
from market_emulator.dataset import DatasetError, PriceDataset, load_dataset
from foundation.price_limits import PriceLimits, nem_price_limits

__all__ = ["Scenario", "build_scenario"]


@dataclass(frozen=True)
class Scenario:
    config: ScenarioConfig
    interval_end: np.ndarray
    """``datetime64[m]`` interval ends, NEM time: the run, then the look-ahead rows."""
    demand_mw: np.ndarray
    historical_rrp_aud_per_mwh: np.ndarray
    """AEMO's real RRP for the same intervals (reference only: the market is emulated)."""
    n_intervals: int
    """Intervals in the run (rows before the look-ahead)."""
    interval_hours: float
    energy_hours: float
    """Hours of energy one interval's MW move: ``interval_hours``, or 1.0 under the
    ``faithful`` accounting (the authors' code)."""
    offer_price_aud_per_mwh: np.ndarray
    """The other players' offer prices ($/MWh; the shape, before any row's shift)."""
    offer_mw: np.ndarray
    cap_aud_per_mwh: np.ndarray
    floor_aud_per_mwh: np.ndarray
    no_battery_price_aud_per_mwh: np.ndarray
    no_battery_unserved_mw: np.ndarray
    steps_per_day: int
    step_of_day: np.ndarray
    """Index of each interval within its day (0 = the interval starting at midnight)."""
    market_demand_mw: np.ndarray | None = None
    """MW the other players serve without the battery, per row (None: ``demand_mw``;
    the history-anchored market: where its shape meets the real price)."""
    price_shift_aud_per_mwh: np.ndarray | None = None
    """Per row, the shift of every offer price (None: none; the history-anchored market)."""
    price_forecast_aud_per_mwh: np.ndarray | None = None
    """(run rows, horizon) forecasts known at bid time (None: the paper's perfect one,
    ``no_battery_price_aud_per_mwh`` over the horizon)."""
    demand_forecast_mw: np.ndarray | None = None
    forecast_source: tuple[str, ...] = ()
    """Per run row, which method gave its forecast."""

    def served_mw(self, t: int) -> float:
        """The MW the other players serve in row t without the battery."""
        return float((self.market_demand_mw if self.market_demand_mw is not None
                      else self.demand_mw)[t])

    def stack(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """The other players' offers in row t: (prices $/MWh, MW)."""
        if self.price_shift_aud_per_mwh is None:
            return self.offer_price_aud_per_mwh, self.offer_mw
        shifted = self.offer_price_aud_per_mwh + self.price_shift_aud_per_mwh[t]
        return (np.clip(shifted, self.floor_aud_per_mwh[t], self.cap_aud_per_mwh[t]),
                self.offer_mw)

    def forecasts(self, t: int) -> tuple[np.ndarray, np.ndarray, str]:
        """Price and demand over the horizon from run row t (shorter at the data's end),
        as known at bid time, and the source."""
        w = self.forecast_window(t)
        if self.price_forecast_aud_per_mwh is None:
            return (self.no_battery_price_aud_per_mwh[w], self.demand_mw[w],
                    "no_battery_price")
        k = w.stop - w.start
        row = self.price_forecast_aud_per_mwh[t, :k]
        if np.isnan(row[-1]):  # (pre-dispatch: the run ends before the horizon does)
            k = int(np.argmax(np.isnan(row)))
        return (self.price_forecast_aud_per_mwh[t, :k], self.demand_forecast_mw[t, :k],
                self.forecast_source[t])

    @property
    def days(self) -> float:
        return self.n_intervals * self.interval_hours / 24.0

    @property
    def faithful(self) -> bool:
        return self.config.accounting == "faithful"

    def forecast_window(self, t: int) -> slice:
        """Rows of the horizon starting at interval ``t`` (shorter at the end of the data)."""
        return slice(t, min(t + self.config.mpc.horizon, len(self.interval_end)))


def build_scenario(config: ScenarioConfig, dataset: PriceDataset | None = None,
                   limits: PriceLimits | None = None) -> Scenario:
    """Join ``config`` with its data; raise :class:`DatasetError` if the span is not covered."""
    dataset = dataset or load_dataset(config.data.dataset)
    limits = limits or nem_price_limits()
    d = config.data
    series = dataset.series(d.region, d.resolution_min)
    first = series.index_of(np.datetime64(d.start, "m"))
    last = series.index_of(np.datetime64(d.end, "m"))
    n = last - first + 1
    stop = min(last + config.mpc.horizon, len(series.interval_end))  # look-ahead rows
    ends = series.interval_end[first:stop]
    if len(ends) < n:
        raise DatasetError(f"the data ends before {d.end}")
    resolution = np.timedelta64(d.resolution_min, "m")
    starts = ends - resolution
    cap = limits.cap_for(starts).astype(float)
    floor = limits.floor_for(starts).astype(float)
    offer_price, offer_mw = other_offers(config)
    demand_series = series.demand_mw
    if not dataset.has_demand:
        # Prices alone (AEMO's monthly tables): the history-anchored market needs only
        # the RRP; its "demand" is the MW its shape serves at the real price.
        if config.market.other_players != "history":
            raise DatasetError(f"{dataset.path.name} has prices but no demand: it drives "
                               "only market.other_players: history")
        demand_series = anchor(*sorted_shape(offer_price, offer_mw), series.rrp_aud_per_mwh)[0]
    demand = demand_series[first:stop]
    rrp = series.rrp_aud_per_mwh[first:stop]
    served, shift = None, None
    if config.market.other_players == "history":
        served, shift = anchor(*sorted_shape(offer_price, offer_mw), rrp)
        prices = np.clip(offer_price[None, :] + shift[:, None], floor[:, None], cap[:, None])
        base = merit_order(prices, offer_mw, served, cap, floor)
    else:
        base = merit_order(offer_price, offer_mw, demand, cap, floor)
    interval_hours = d.resolution_min / 60.0
    steps_per_day = int(24 * 60 // d.resolution_min)
    if config.mpc.forecast in ("predispatch", "predispatch_corrected"):
        forecast = _predispatch(config, ends[:n], offer_price, offer_mw,
                                realised=base.price_aud_per_mwh[:n], floor=floor, cap=cap)
    else:
        forecast = _forecasts(config, series, first, n, base.price_aud_per_mwh,
                              steps_per_day, limits, demand_series)
    return Scenario(
        config=config,
        interval_end=ends,
        demand_mw=demand,
        historical_rrp_aud_per_mwh=series.rrp_aud_per_mwh[first:stop],
        n_intervals=n,
        interval_hours=interval_hours,
        energy_hours=1.0 if config.accounting == "faithful" else interval_hours,
        offer_price_aud_per_mwh=offer_price,
        offer_mw=offer_mw,
        cap_aud_per_mwh=cap,
        floor_aud_per_mwh=floor,
        no_battery_price_aud_per_mwh=base.price_aud_per_mwh,
        no_battery_unserved_mw=base.unserved_mw,
        steps_per_day=steps_per_day,
        step_of_day=((starts - starts.astype("datetime64[D]")).astype("timedelta64[m]")
                     .astype(np.int64) // d.resolution_min),
        market_demand_mw=served,
        price_shift_aud_per_mwh=shift,
        **forecast,
    )


_WARMUP_DAYS = 60
"""History a forecaster known at bid time may have from before ``data.start``."""


def _predispatch(config: ScenarioConfig, ends: np.ndarray, offer_price: np.ndarray,
                 offer_mw: np.ndarray, *, realised: np.ndarray, floor: np.ndarray,
                 cap: np.ndarray) -> dict:
    """AEMO's pre-dispatch as the forecast known at bid time. The rule: the bid for an
    interval is due at its start (the gate); the run used is the latest published
    (``LASTCHANGED``) at or before it, in practice the one whose first period ends at
    that start, published about 29 minutes earlier (a run whose first period is the
    interval itself is published about a minute after its gate). Its periods from the
    interval on are the forecast: as many as the run has, up to the horizon (the rest
    NaN, cut off in :meth:`Scenario.forecasts`). The demand forecast is the MW the
    market's shape serves at each forecast price (the table has no demand).

    ``predispatch_corrected``: the same runs, each value moved by pre-dispatch's error at
    its price level as known at the gate (:func:`~market_emulator.forecast.corrected_by_level`,
    from ``realised``, the no-battery prices of the intervals already cleared)."""
    from market_emulator.dataset import predispatch_path
    from market_emulator.forecast import corrected_by_level
    from market_emulator.monthly import MonthlyTableError, load_predispatch

    d = config.data
    if d.resolution_min != 30:
        raise DatasetError("mpc.forecast: predispatch forecasts half-hours: data.resolution_min "
                           "must be 30 (AEMO's P5MIN is not in the data)")
    try:
        pd_ = load_predispatch(predispatch_path(d.dataset), d.region)
    except MonthlyTableError as exc:
        raise DatasetError(f"mpc.forecast: predispatch: {exc}") from exc
    horizon = config.mpc.horizon
    n = len(ends)
    price = np.full((n, horizon), np.nan)
    gates = (ends - np.timedelta64(d.resolution_min, "m")).astype("datetime64[s]")
    shape = sorted_shape(offer_price, offer_mw)
    for i in range(n):
        got = pd_.forecast_for(gates[i], ends[i], horizon)
        if isinstance(got, str):
            raise DatasetError(f"mpc.forecast: predispatch: {got} (the bid for the interval "
                               f"ending {ends[i]} is due at {gates[i]})")
        price[i, :got[1].size] = got[1]
    how = config.mpc.forecast
    if how == "predispatch_corrected":
        price = corrected_by_level(price, np.asarray(realised, float),
                                   floor_aud_per_mwh=np.asarray(floor, float),
                                   cap_aud_per_mwh=np.asarray(cap, float))
    demand = np.where(np.isnan(price), np.nan, anchor(*shape, np.nan_to_num(price))[0])
    return {"price_forecast_aud_per_mwh": price, "demand_forecast_mw": demand,
            "forecast_source": (how,) * n}


def _forecasts(config: ScenarioConfig, series, first: int, n: int,
               no_battery: np.ndarray, steps_per_day: int, limits: PriceLimits,
               demand_series: np.ndarray) -> dict:
    """The forecast fields of a scenario: none for the paper's perfect forecast, else the
    forecaster's over the run, from the no-battery price and the demand it has seen."""
    name = config.mpc.forecast
    if name == "no_battery_clearing_price":
        return {}
    from market_emulator.forecast import forecast_matrix, make_forecaster

    start = max(0, first - _WARMUP_DAYS * steps_per_day)
    if start == first:
        raise DatasetError(f"mpc.forecast {name!r} needs data before {config.data.start} to "
                           "learn from: the dataset starts there")
    # Before the run the no-battery price is the market's without the battery: the RRP in
    # the history-anchored market; the stack's price at the demand otherwise.
    before = series.rrp_aud_per_mwh[start:first]
    if config.market.other_players != "history":
        price, mw = other_offers(config)
        starts = series.interval_end[start:first] - np.timedelta64(config.data.resolution_min, "m")
        before = merit_order(price, mw, series.demand_mw[start:first],
                             limits.cap_for(starts).astype(float),
                             limits.floor_for(starts).astype(float)).price_aud_per_mwh
    price_series = np.concatenate([before, no_battery[:n]])
    demand_series = demand_series[start:first + n]
    ends = series.interval_end[start]
    weekday = int(((ends - np.timedelta64(config.data.resolution_min, "m"))
                   .astype("datetime64[D]").astype(np.int64) + 3) % 7)  # 1970-01-01: Thursday
    # The market's forecast, the same for every bidder and seed (seed 0 of its own).
    forecaster = make_forecaster(name, steps_per_day, seed=0, weekday_of_first=weekday)
    p, dem, how = forecast_matrix(forecaster, price_series, demand_series, first - start, n,
                                  config.mpc.horizon)
    return {"price_forecast_aud_per_mwh": p, "demand_forecast_mw": dem,
            "forecast_source": tuple(how)}
