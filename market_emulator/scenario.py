"""A scenario made concrete: the config joined with its data, ready to simulate.

The run spans ``data.start`` to ``data.end`` (interval ends, inclusive). Rows past the
end, up to the MPC horizon, are kept as *look-ahead* so the last intervals' forecasts
cover a full horizon where the data has them (the paper's span ends 2018-10-01; the
shipped data runs to 2018-11-01).

The forecast of the paper is perfect foresight of the no-battery clearing price: the
other players' stack cleared against the demand alone, computed here once for every row
by one vectorised :func:`~market_emulator.clearing.merit_order`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from foundation.config import ScenarioConfig
from market_emulator.clearing import merit_order
from market_emulator.dataset import DatasetError, PriceDataset, load_dataset
from market_emulator.price_limits import PriceLimits, nem_price_limits

__all__ = ["Scenario", "build_scenario", "other_offers"]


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
    offer_mw: np.ndarray
    cap_aud_per_mwh: np.ndarray
    floor_aud_per_mwh: np.ndarray
    no_battery_price_aud_per_mwh: np.ndarray
    no_battery_unserved_mw: np.ndarray
    steps_per_day: int
    step_of_day: np.ndarray
    """Index of each interval within its day (0 = the interval starting at midnight)."""

    @property
    def days(self) -> float:
        return self.n_intervals * self.interval_hours / 24.0

    @property
    def faithful(self) -> bool:
        return self.config.accounting == "faithful"

    def forecast_window(self, t: int) -> slice:
        """Rows of the horizon starting at interval ``t`` (shorter at the end of the data)."""
        return slice(t, min(t + self.config.mpc.horizon, len(self.interval_end)))


def other_offers(config: ScenarioConfig) -> tuple[np.ndarray, np.ndarray]:
    """The other players' stack (prices $/MWh, MW): the fixed offers, or the region's
    fleet (:mod:`market_emulator.fleet`)."""
    m = config.market
    if m.other_players == "fleet":
        from market_emulator.fleet import fleet_stack

        stack = fleet_stack(m.fleet, config.data.region)  # type: ignore[arg-type]
        return stack.offer_price_aud_per_mwh, stack.offer_mw
    return (np.array([o.price_aud_per_mwh for o in m.offers], dtype=float),
            np.array([o.power_mw for o in m.offers], dtype=float))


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
    demand = series.demand_mw[first:stop]
    base = merit_order(offer_price, offer_mw, demand, cap, floor)
    interval_hours = d.resolution_min / 60.0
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
        steps_per_day=int(24 * 60 // d.resolution_min),
        step_of_day=((starts - starts.astype("datetime64[D]")).astype("timedelta64[m]")
                     .astype(np.int64) // d.resolution_min),
    )
