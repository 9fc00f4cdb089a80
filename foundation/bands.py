"""The NEM's rules for a battery's band bid (:class:`gateway.messages.BandBid`): one
place, applied by the market's gate (each broken rule a named rejection) and by the
in-process market alike, and used by bidders to build bids that pass.

A bidirectional battery bids as the NEM's scheduled generator and scheduled load did
before the integrated-storage rules: for each side,

- **ten price bands** (``N_BANDS``), strictly increasing, each within the market floor and
  cap (``band_count``, ``band_prices_not_increasing``, ``band_price_outside_limits``);
- the prices are **fixed for the trading day** (04:00 to 04:00 NEM time): the day's first
  bid sets them, and a later bid with other prices is refused (``band_price_changed``);
- an **availability per band** for the interval and a **maximum availability** (MW, >= 0:
  ``band_availability_negative``; the maximum within the battery's power limit:
  ``max_availability_above_capacity``); the bands may add up to more than the maximum,
  which then caps dispatch, cheapest generation band first, dearest load band first;
- a **rebid** (a later bid of the day whose availabilities differ from the last one that
  counted) must carry a reason (``rebid_without_reason``); prices never change by rebid;
- the bid is for the trading day of its interval (``band_trading_day``).

Two rules of this market rather than the NEM's: the two sides may not cross (a load band
with availability priced at or above a generation band with availability would buy the
battery's own energy: ``band_sides_cross``), and where the market adds the battery's load
to the demand whatever its price (``add_to_demand``, the paper's rule) a bid may not
offer both sides in one interval (``band_both_sides``).

Whether the whole of each side can be dispatched without breaking the battery's state of
energy is :func:`foundation.feasibility.check_bid`'s, as for a single pair.

The single price-quantity pair is the one-band case (:func:`pair_as_bands`): cleared as
bands, it clears exactly as the pair does (tested bit for bit).

An offer **curve** (``BandBid.kind == "curve"``) is cleared the same way, and keeps the
same rules but two: it may have from 1 to ``MAX_CURVE_STEPS`` steps per side (not ten),
and its prices are its own every interval (no trading day's rules: no fixed prices, no
rebid reason). It is not a bid the NEM takes: the research upper bound of a curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Literal, NamedTuple

from foundation.battery import POWER_TOLERANCE_MW
from foundation.config import BatteryConfig
from gateway.messages import BandBid

__all__ = ["BAND_REJECTIONS", "MAX_CURVE_STEPS", "N_BANDS", "BandBook", "Rejection", "check_bands",
           "effective_mw", "generation_steps", "load_steps", "most_bought", "most_sold",
           "pair_as_bands", "trading_day"]

N_BANDS = 10
"""Price bands per side, as in the NEM."""
MAX_CURVE_STEPS = 100
"""Steps per side of an offer curve at most (a bid stays well under its 16 KiB on the
wire)."""

TRADING_DAY_START = timedelta(hours=4)
"""A NEM trading day starts at 04:00: its first interval ends at 04:05 (04:30 at 30 min)."""

BAND_REJECTIONS = ("band_count", "band_prices_not_increasing", "band_price_outside_limits",
                   "band_availability_negative", "max_availability_above_capacity",
                   "band_sides_cross", "band_both_sides", "band_trading_day",
                   "band_price_changed", "rebid_without_reason")
"""Every rejection this module names, in the order they are checked."""


class Rejection(NamedTuple):
    kind: str
    """One of :data:`BAND_REJECTIONS`."""
    reason: str


def trading_day(interval_end: datetime | str) -> str:
    """The trading day (ISO date) of the interval that ends at ``interval_end``."""
    end = datetime.fromisoformat(interval_end) if isinstance(interval_end, str) else interval_end
    return (end - TRADING_DAY_START - timedelta(microseconds=1)).date().isoformat()


def effective_mw(mw: tuple[float, ...], max_mw: float) -> list[float]:
    """Each band's availability once the maximum caps their sum, in the given order (the
    order dispatch takes them: generation cheapest first, load dearest first)."""
    out, room = [], max(max_mw, 0.0)
    for q in mw:
        take = min(max(q, 0.0), room)
        out.append(take)
        room -= take
    return out


def generation_steps(bands: BandBid) -> list[tuple[float, float]]:
    """(price, MW) of each generation band in dispatch order, cheapest first, its
    availability capped by the maximum."""
    return list(zip(bands.generation_price_aud_per_mwh,
                    effective_mw(bands.generation_mw, bands.max_generation_mw), strict=True))


def load_steps(bands: BandBid) -> list[tuple[float, float]]:
    """(price, MW) of each load band in dispatch order, dearest first, its availability
    capped by the maximum."""
    return list(zip(reversed(bands.load_price_aud_per_mwh),
                    effective_mw(tuple(reversed(bands.load_mw)), bands.max_load_mw),
                    strict=True))


def most_sold(bands: BandBid) -> float:
    """The most the bid can generate (MW): every generation band dispatched."""
    return sum(q for _, q in generation_steps(bands))


def most_bought(bands: BandBid) -> float:
    """The most the bid can consume (MW): every load band dispatched."""
    return sum(q for _, q in load_steps(bands))


def check_bands(bands: BandBid, *, floor_aud_per_mwh: float, cap_aud_per_mwh: float,
                max_discharge_mw: float, max_charge_mw: float,
                load_rule: Literal["add_to_demand", "demand_bid"]) -> Rejection | None:
    """The rules one bid must keep on its own (the trading day's are :class:`BandBook`'s)."""
    sides = (("generation", bands.generation_price_aud_per_mwh, bands.generation_mw,
              bands.max_generation_mw, max_discharge_mw),
             ("load", bands.load_price_aud_per_mwh, bands.load_mw, bands.max_load_mw,
              max_charge_mw))
    curve = bands.kind == "curve"
    for side, prices, mw, _, _ in sides:
        if curve and not (1 <= len(prices) == len(mw) <= MAX_CURVE_STEPS):
            return Rejection("band_count", f"{side}: {len(prices)} prices and {len(mw)} "
                             f"availabilities, a curve takes 1 to {MAX_CURVE_STEPS} of each")
        if not curve and (len(prices) != N_BANDS or len(mw) != N_BANDS):
            return Rejection("band_count", f"{side}: {len(prices)} prices and {len(mw)} "
                             f"availabilities, the NEM takes {N_BANDS} of each")
    for side, prices, _, _, _ in sides:
        for i in range(1, len(prices)):
            if not prices[i] > prices[i - 1]:
                return Rejection("band_prices_not_increasing",
                                 f"{side} band {i + 1} at {prices[i]} $/MWh is not above band "
                                 f"{i} at {prices[i - 1]} $/MWh")
        if prices[0] < floor_aud_per_mwh or prices[-1] > cap_aud_per_mwh:
            return Rejection("band_price_outside_limits",
                             f"{side} band prices {prices[0]} to {prices[-1]} $/MWh leave "
                             f"[{floor_aud_per_mwh}, {cap_aud_per_mwh}]")
    for side, _, mw, max_mw, _ in sides:
        if min(mw) < 0 or max_mw < 0:
            return Rejection("band_availability_negative",
                             f"{side}: availabilities must be >= 0 MW (least "
                             f"{min(*mw, max_mw)} MW)")
    for side, _, _, max_mw, limit in sides:
        if max_mw > limit + POWER_TOLERANCE_MW:
            return Rejection("max_availability_above_capacity",
                             f"{side}: maximum availability {max_mw} MW is above the "
                             f"battery's {limit} MW")
    gen = [p for p, q in generation_steps(bands) if q > 0]
    load = [p for p, q in load_steps(bands) if q > 0]
    if gen and load:
        if load_rule == "add_to_demand":
            return Rejection("band_both_sides",
                             "this market adds the battery's load to the demand whatever its "
                             "price, so a bid may offer generation or load in an interval, "
                             "not both")
        if max(load) >= min(gen):
            return Rejection("band_sides_cross",
                             f"a load band at {max(load)} $/MWh is at or above a generation "
                             f"band at {min(gen)} $/MWh: the battery would buy its own energy")
    return None


def _availability(b: BandBid) -> tuple:
    return (b.generation_mw, b.max_generation_mw, b.load_mw, b.max_load_mw)


@dataclass
class BandBook:
    """One battery's standing bid in the trading day: the prices its first bid of the
    day fixed and the availabilities of the last bid that counted."""

    day: str | None = None
    generation_price_aud_per_mwh: tuple[float, ...] = ()
    load_price_aud_per_mwh: tuple[float, ...] = ()
    last: tuple | None = None

    def check(self, bands: BandBid, interval_end: datetime | str, *,
              floor_aud_per_mwh: float, cap_aud_per_mwh: float, battery: BatteryConfig,
              load_rule: Literal["add_to_demand", "demand_bid"]) -> Rejection | None:
        """Every rule, in :data:`BAND_REJECTIONS`' order: the bid's own
        (:func:`check_bands`), then the trading day's (:meth:`violation`)."""
        return (check_bands(bands, floor_aud_per_mwh=floor_aud_per_mwh,
                            cap_aud_per_mwh=cap_aud_per_mwh,
                            max_discharge_mw=battery.max_discharge_mw,
                            max_charge_mw=battery.max_charge_mw, load_rule=load_rule)
                or self.violation(bands, interval_end))

    def violation(self, bands: BandBid, interval_end: datetime | str) -> Rejection | None:
        """The trading day's rules (no change to the book; a curve keeps none)."""
        if bands.kind == "curve":
            return None
        day = trading_day(interval_end)
        if bands.trading_day != day:
            return Rejection("band_trading_day", f"the bid is for trading day "
                             f"{bands.trading_day}, the interval is in {day}")
        if self.day != day:
            return None  # the day's first bid: it sets the prices
        for side, fixed, new in (
                ("generation", self.generation_price_aud_per_mwh,
                 bands.generation_price_aud_per_mwh),
                ("load", self.load_price_aud_per_mwh, bands.load_price_aud_per_mwh)):
            if tuple(new) != tuple(fixed):
                i = next(i for i, (a, b) in enumerate(zip(fixed, new, strict=True)) if a != b)
                return Rejection("band_price_changed",
                                 f"{side} band {i + 1} is {new[i]} $/MWh, the trading day "
                                 f"{day} fixed it at {fixed[i]} $/MWh: a rebid changes "
                                 "availabilities, never prices")
        if _availability(bands) != self.last and not bands.rebid_reason.strip():
            return Rejection("rebid_without_reason",
                             "availabilities differ from the bid before in the trading day: "
                             "a rebid must say why (rebid_reason)")
        return None

    def count(self, bands: BandBid) -> None:
        """The bid counted (cleared): it stands until the next one (a curve stands for
        its interval only)."""
        if bands.kind == "curve":
            return
        if self.day != bands.trading_day:
            self.day = bands.trading_day
            self.generation_price_aud_per_mwh = tuple(bands.generation_price_aud_per_mwh)
            self.load_price_aud_per_mwh = tuple(bands.load_price_aud_per_mwh)
        self.last = _availability(bands)


def pair_as_bands(price_aud_per_mwh: float, power_mw: float, day: str, *,
                  floor_aud_per_mwh: float, cap_aud_per_mwh: float) -> BandBid:
    """The single pair as a band bid: its MW in one band at its price, on its side; the
    other bands empty, priced evenly between the floor and the cap around it."""
    def prices(at: float) -> tuple[float, ...]:
        # Band 1 holds the pair; nine empty bands above it up to the cap (strictly
        # increasing: the pair's price must be below the cap).
        step = (cap_aud_per_mwh - at) / N_BANDS
        return tuple(at + i * step for i in range(N_BANDS))

    if not (math.isfinite(price_aud_per_mwh) and price_aud_per_mwh < cap_aud_per_mwh):
        raise ValueError(f"the pair's price {price_aud_per_mwh} must be finite and below the "
                         f"cap {cap_aud_per_mwh} to be a band")
    zero = (0.0,) * N_BANDS
    gen = max(power_mw, 0.0)
    load = max(-power_mw, 0.0)
    return BandBid(trading_day=day,
                   generation_price_aud_per_mwh=prices(price_aud_per_mwh),
                   generation_mw=(gen,) + zero[1:], max_generation_mw=gen,
                   load_price_aud_per_mwh=prices(price_aud_per_mwh),
                   load_mw=(load,) + zero[1:], max_load_mw=load)
