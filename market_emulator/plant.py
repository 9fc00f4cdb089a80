"""The battery plant: the one place the state of energy changes.

The energy model is :mod:`foundation.battery` (shared with the MPC and the shield).

A dispatch beyond the power limits or one that would leave the energy limits is an
:class:`InfeasibleDispatchError`: never a silent clip. Round-off up to
``SOE_TOLERANCE_MWH`` is absorbed (the state is set exactly on the limit). Only the
``faithful`` accounting clips, because the authors' code did; it counts each clip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foundation.battery import POWER_TOLERANCE_MW, SOE_TOLERANCE_MWH, soe_after
from foundation.config import BatteryConfig

__all__ = ["BatteryPlant", "InfeasibleDispatchError"]


class InfeasibleDispatchError(ValueError):
    """A dispatch the battery cannot physically follow."""


@dataclass
class BatteryPlant:
    """A battery's physical state, changed only by :meth:`apply`."""

    spec: BatteryConfig
    energy_hours: float
    """Hours of energy one interval's MW move (interval length; 1.0 under ``faithful``)."""
    soe_mwh: float
    clip_soe: bool = False
    """True only for the ``faithful`` accounting: clip instead of raising."""
    clipped_mwh: float = 0.0
    """Total energy clipped away (``faithful`` only; 0 otherwise)."""
    clip_events: int = 0

    @classmethod
    def from_config(cls, spec: BatteryConfig, energy_hours: float, *,
                    clip_soe: bool = False) -> BatteryPlant:
        if not energy_hours > 0:
            raise ValueError(f"energy_hours must be > 0, got {energy_hours}")
        return cls(spec=spec, energy_hours=energy_hours, soe_mwh=spec.initial_soe_mwh,
                   clip_soe=clip_soe)

    def check(self, power_mw: float, soe_mwh: float | None = None) -> str | None:
        """Why ``power_mw`` is infeasible now (from ``soe_mwh`` when given: a shadow
        trajectory's state, itself checked against the limits), or None when the plant can
        follow it."""
        s = self.spec
        soe = self.soe_mwh if soe_mwh is None else float(soe_mwh)
        if soe_mwh is not None and not (math.isfinite(soe)
                                        and s.soe_min_mwh <= soe <= s.energy_capacity_mwh):
            return (f"state of energy {soe_mwh} MWh outside [{s.soe_min_mwh}, "
                    f"{s.energy_capacity_mwh}] MWh")
        if not math.isfinite(power_mw):
            return f"dispatch {power_mw} MW is not finite"
        if power_mw > s.max_discharge_mw + POWER_TOLERANCE_MW:
            return f"discharge {power_mw} MW exceeds the limit {s.max_discharge_mw} MW"
        if -power_mw > s.max_charge_mw + POWER_TOLERANCE_MW:
            return f"charge {-power_mw} MW exceeds the limit {s.max_charge_mw} MW"
        if self.clip_soe:
            return None
        after = soe_after(s, soe, power_mw, self.energy_hours)
        if after < s.soe_min_mwh - SOE_TOLERANCE_MWH:
            return (f"discharge {power_mw} MW from {soe:.6f} MWh would leave "
                    f"{after:.6f} MWh, below the minimum {s.soe_min_mwh} MWh")
        if after > s.energy_capacity_mwh + SOE_TOLERANCE_MWH:
            return (f"charge {-power_mw} MW from {soe:.6f} MWh would reach "
                    f"{after:.6f} MWh, above the capacity {s.energy_capacity_mwh} MWh")
        return None

    def apply(self, power_mw: float) -> float:
        """Follow a dispatch for one interval; return the new state of energy (MWh)."""
        reason = self.check(power_mw)
        if reason is not None:
            raise InfeasibleDispatchError(reason)
        s = self.spec
        after = soe_after(s, self.soe_mwh, power_mw, self.energy_hours)
        bounded = min(max(after, s.soe_min_mwh), s.energy_capacity_mwh)
        if self.clip_soe and abs(bounded - after) > SOE_TOLERANCE_MWH:
            self.clipped_mwh += abs(bounded - after)
            self.clip_events += 1
        self.soe_mwh = bounded
        return self.soe_mwh
