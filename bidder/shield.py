"""The shield: every bid that leaves the bidder is physically and market-feasible.

A bid is *safe* when its price and power are finite, its power is within the battery's
limits (paper eqs. 7-8), its price within the market floor and the cap in force for the
interval, and the state of energy stays within its limits (eq. 9) if the *whole* offer
is dispatched (a partly dispatched offer then stays within them too: the state moves
monotonically with the dispatched MW). No bid is always safe.

:meth:`Shield.apply` keeps a safe proposal unchanged, replaces an unsafe one by the
supervisor's bid, and an unsafe supervisor bid by no bid. It reports what was wrong
*before* the shield, by kind and magnitude (the reward's penalty, later, uses them).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Literal

from gateway.messages import Bid, MarketState, Telemetry
from pricemaker.battery import POWER_TOLERANCE_MW, SOE_TOLERANCE_MWH, soe_after
from pricemaker.config import BatteryConfig

__all__ = ["Shield", "ShieldDecision", "Violations", "VIOLATION_KINDS"]

VIOLATION_KINDS = ("non_finite", "power_limit", "price_range", "soe_min", "soe_max")


@dataclass(frozen=True)
class Violations:
    """What is wrong with a bid; all zero / False when it is safe."""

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


@dataclass(frozen=True)
class ShieldDecision:
    """The bid that goes out, and why."""

    bid: Bid | None
    source: Literal["proposed", "supervisor", "none"]
    proposed: Violations
    """Violations of the proposed bid (before the shield)."""
    supervisor: Violations
    """Violations of the supervisor's bid (checked only when the proposal was unsafe)."""

    @property
    def fired(self) -> bool:
        """True when the proposal did not go out unchanged."""
        return self.source != "proposed"


class Shield:
    """Checks bids against one battery's limits; stateless apart from its counters."""

    def __init__(self, battery: BatteryConfig, energy_hours: float):
        self.battery = battery
        self.energy_hours = energy_hours
        self.counts: Counter[str] = Counter()
        """Violations before the shield, by kind, over every :meth:`apply`."""

    def check(self, bid: Bid | None, state: MarketState, telemetry: Telemetry) -> Violations:
        if bid is None:
            return SAFE
        price, power = bid.price_aud_per_mwh, bid.power_mw
        if not (math.isfinite(price) and math.isfinite(power)):
            return Violations(non_finite=True)
        b = self.battery
        power_excess = max(power - telemetry.max_discharge_mw, -power - telemetry.max_charge_mw,
                           0.0)
        price_excess = max(price - state.price_cap_aud_per_mwh,
                           state.price_floor_aud_per_mwh - price, 0.0)
        after = soe_after(b, telemetry.soe_mwh, power, self.energy_hours)
        below = max(telemetry.soe_min_mwh - after, 0.0)
        above = max(after - telemetry.soe_max_mwh, 0.0)
        return Violations(
            power_excess_mw=power_excess if power_excess > POWER_TOLERANCE_MW else 0.0,
            price_excess_aud_per_mwh=price_excess,
            soe_below_min_mwh=below if below > SOE_TOLERANCE_MWH else 0.0,
            soe_above_max_mwh=above if above > SOE_TOLERANCE_MWH else 0.0,
        )

    def apply(self, proposed: Bid | None, supervisor: Bid | None, state: MarketState,
              telemetry: Telemetry) -> ShieldDecision:
        found = self.check(proposed, state, telemetry)
        self.counts.update(found.kinds)
        if not found.any:
            return ShieldDecision(proposed, "proposed", found, SAFE)
        sup = self.check(supervisor, state, telemetry)
        if supervisor is not None and not sup.any:
            return ShieldDecision(supervisor, "supervisor", found, sup)
        return ShieldDecision(None, "none", found, sup)
