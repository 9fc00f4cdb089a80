"""Is a bid feasible? The one check that the bidder's shield applies before a bid leaves
and the market applies again to the bid it cleared (its audit: a shield bug cannot hide).

A bid is *feasible* when its price and power are finite, its power is within the
battery's limits (paper eqs. 7-8), its price within the market floor and the cap in
force for the interval, and the state of energy stays within its limits (eq. 9) if the
*whole* offer is dispatched (a partly dispatched offer then stays within them too: the
state moves monotonically with the dispatched MW). No bid is always feasible. A band bid
(``Bid.bands``) is feasible when the whole of each side is: the most it can sell and the
most it can buy (its bands capped by their maximum), every band price within the limits;
the NEM's own rules for bands are :mod:`foundation.bands`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foundation.bands import most_bought, most_sold
from foundation.battery import POWER_TOLERANCE_MW, SOE_TOLERANCE_MWH, soe_after
from foundation.config import BatteryConfig
from gateway.messages import Bid, MarketState, Telemetry

__all__ = ["SAFE", "VIOLATION_KINDS", "Violations", "check_bid"]

VIOLATION_KINDS = ("non_finite", "power_limit", "price_range", "soe_min", "soe_max")


@dataclass(frozen=True)
class Violations:
    """What is wrong with a bid; all zero / False when it is feasible."""

    non_finite: bool = False
    power_excess_mw: float = 0.0
    """MW beyond the discharge or charge limit (eqs. 7-8)."""
    price_excess_aud_per_mwh: float = 0.0
    """$/MWh beyond the cap or below the floor."""
    soe_below_min_mwh: float = 0.0
    """MWh below the minimum if the whole offer were dispatched (eq. 9)."""
    soe_above_max_mwh: float = 0.0
    """MWh above the capacity if the whole offer were dispatched (eq. 9)."""

    @property
    def kinds(self) -> tuple[str, ...]:
        flags = (self.non_finite, self.power_excess_mw > 0, self.price_excess_aud_per_mwh > 0,
                 self.soe_below_min_mwh > 0, self.soe_above_max_mwh > 0)
        return tuple(k for k, f in zip(VIOLATION_KINDS, flags, strict=True) if f)

    @property
    def any(self) -> bool:
        return bool(self.kinds)


SAFE = Violations()


def check_bid(battery: BatteryConfig, energy_hours: float, bid: Bid | None,
              state: MarketState, telemetry: Telemetry) -> Violations:
    """What ``bid`` breaks, for a battery whose limits and state of energy are in
    ``telemetry``, in the interval of ``state`` (None, no bid, breaks nothing)."""
    if bid is None:
        return SAFE
    price, power = bid.price_aud_per_mwh, bid.power_mw
    if not (math.isfinite(price) and math.isfinite(power)):
        return Violations(non_finite=True)
    prices, powers = [price], [power]
    if bid.bands is not None:
        b = bid.bands
        prices += [*b.generation_price_aud_per_mwh, *b.load_price_aud_per_mwh]
        powers = [most_sold(b), -most_bought(b)]
        if not all(map(math.isfinite, prices + powers)):
            return Violations(non_finite=True)
    power_excess = max(max(p - telemetry.max_discharge_mw, -p - telemetry.max_charge_mw)
                       for p in powers)
    power_excess = max(power_excess, 0.0)
    price_excess = max(max(max(prices) - state.price_cap_aud_per_mwh,
                           state.price_floor_aud_per_mwh - min(prices)), 0.0)
    afters = [soe_after(battery, telemetry.soe_mwh, p, energy_hours) for p in powers]
    below = max(telemetry.soe_min_mwh - min(afters), 0.0)
    above = max(max(afters) - telemetry.soe_max_mwh, 0.0)
    return Violations(
        power_excess_mw=power_excess if power_excess > POWER_TOLERANCE_MW else 0.0,
        price_excess_aud_per_mwh=price_excess,
        soe_below_min_mwh=below if below > SOE_TOLERANCE_MWH else 0.0,
        soe_above_max_mwh=above if above > SOE_TOLERANCE_MWH else 0.0,
    )
