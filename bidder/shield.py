"""The shield: every bid that leaves the bidder is physically and market-feasible.

Feasibility is :func:`foundation.feasibility.check_bid` (the market audits the cleared bid
with the same function). :meth:`Shield.apply` keeps a feasible proposal unchanged,
replaces an infeasible one by the supervisor's bid, and an infeasible supervisor bid by
no bid. It reports what was wrong *before* the shield, by kind and magnitude (the
learner's penalty uses them).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Literal

from foundation.config import BatteryConfig
from foundation.feasibility import SAFE, VIOLATION_KINDS, Violations, check_bid
from gateway.messages import Bid, MarketState, Telemetry

__all__ = ["Shield", "ShieldDecision", "Violations", "VIOLATION_KINDS"]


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
        return check_bid(self.battery, self.energy_hours, bid, state, telemetry)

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
