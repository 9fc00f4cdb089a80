"""Typed messages between the market side and the bidder, declared once.

In one process (``pricemaker simulate``) they are passed as objects; the services issue
puts them on Zenoh keys as UTF-8 JSON objects with these field names. Sign convention:
``power_mw`` > 0 generates (discharges), < 0 consumes (charges).
"""

from __future__ import annotations

import msgspec

__all__ = ["SCHEMA_VERSION", "Bid", "MarketState", "Telemetry"]

SCHEMA_VERSION = 1


class _Message(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    schema_version: int = SCHEMA_VERSION


class MarketState(_Message):
    """What the market publishes before gate closure of ``interval_id``."""

    market_id: str
    interval_id: int
    """0-based index of the interval within the run."""
    interval_end: str
    """End of the interval, ISO 8601, NEM time (UTC+10, no DST)."""
    interval_hours: float
    """Length of the interval in hours (0.5 for a 30-minute trading interval)."""
    step_of_day: int
    """Index of the interval within its day (0 = the interval ending 00:00 + length)."""
    steps_per_day: int
    price_forecast_aud_per_mwh: tuple[float, ...]
    """Forecast clearing price from this interval over the horizon (index 0 = this one)."""
    demand_forecast_mw: tuple[float, ...]
    """Forecast demand over the same horizon."""
    last_clearing_price_aud_per_mwh: float | None
    """Clearing price of the previous interval (None before the first)."""
    price_cap_aud_per_mwh: float
    price_floor_aud_per_mwh: float


class Bid(_Message):
    """One battery's offer for one interval: a price and a signed quantity."""

    agent_id: str
    interval_id: int
    price_aud_per_mwh: float
    power_mw: float
    """+ offer to generate (discharge), - bid to consume (charge)."""
    sequence: int = 0


class Telemetry(_Message):
    """The plant's state after an interval: the bidder's only source of state of energy."""

    agent_id: str
    interval_id: int
    """The last interval applied (-1 before the first)."""
    soe_mwh: float
    soe_min_mwh: float
    soe_max_mwh: float
    max_discharge_mw: float
    max_charge_mw: float
