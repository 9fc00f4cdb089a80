"""The shield: every bid that leaves the bidder is physically and market-feasible.

Feasibility is :func:`foundation.feasibility.check_bid` (the market audits the cleared bid
with the same function). :meth:`Shield.apply` keeps a feasible proposal unchanged,
cuts an offer curve that would move too much energy (its maximum availabilities capped at
what the state of energy allows: then feasible at every price, its shape kept below the
cut), replaces any other infeasible proposal by the supervisor's bid, and an infeasible
supervisor bid by no bid. It reports what was wrong *before* the shield, by kind and magnitude (the
learner's penalty uses them).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Literal

import msgspec

from foundation.battery import power_range_now
from foundation.config import BatteryConfig
from foundation.feasibility import SAFE, VIOLATION_KINDS, Violations, check_bid
from gateway.messages import Bid, MarketState, Telemetry

__all__ = ["Shield", "ShieldDecision", "Violations", "VIOLATION_KINDS"]


@dataclass(frozen=True)
class ShieldDecision:
    """The bid that goes out, and why."""

    bid: Bid | None
    source: Literal["proposed", "cut", "supervisor", "none"]
    """``cut``: the proposal, an offer curve, cut to what the battery can do."""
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

    def cut(self, bid: Bid | None, telemetry: Telemetry) -> Bid | None:
        """An offer curve with its maximum availabilities capped at the most the battery
        can discharge and charge now (None: not a curve)."""
        if bid is None or bid.bands is None or bid.bands.kind != "curve":
            return None
        sell, buy = power_range_now(self.battery, telemetry, self.energy_hours)
        b = bid.bands
        # (a hair inside: the cut bid must pass the same check that caught it)
        bands = msgspec.structs.replace(
            b, max_generation_mw=min(b.max_generation_mw, sell * (1 - 1e-12)),
            max_load_mw=min(b.max_load_mw, buy * (1 - 1e-12)))
        return msgspec.structs.replace(bid, bands=bands,
                                       power_mw=min(max(bid.power_mw, -buy), sell))

    def check(self, bid: Bid | None, state: MarketState, telemetry: Telemetry) -> Violations:
        return check_bid(self.battery, self.energy_hours, bid, state, telemetry)

    def apply(self, proposed: Bid | None, supervisor: Bid | None, state: MarketState,
              telemetry: Telemetry) -> ShieldDecision:
        found = self.check(proposed, state, telemetry)
        self.counts.update(found.kinds)
        if not found.any:
            return ShieldDecision(proposed, "proposed", found, SAFE)
        cut = self.cut(proposed, telemetry)
        if cut is not None and not self.check(cut, state, telemetry).any:
            return ShieldDecision(cut, "cut", found, SAFE)
        sup = self.check(supervisor, state, telemetry)
        if supervisor is not None and not sup.any:
            return ShieldDecision(supervisor, "supervisor", found, sup)
        return ShieldDecision(None, "none", found, sup)
