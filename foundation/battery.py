"""The battery's energy model, shared by the plant (which applies it), the MPC (which
plans with it) and the shield (which checks bids against it).

Sign convention: ``power_mw`` > 0 discharges (generation), < 0 charges (consumption).
Over one interval of ``energy_hours``:

    discharge p > 0:  soe <- soe - p * energy_hours / discharge_efficiency
    charge    p < 0:  soe <- soe + |p| * energy_hours * charge_efficiency

The paper's eq. 5 multiplies discharge by the efficiency; dividing is the physics (a
battery withdraws more than it delivers). With efficiency 1, the paper's setting, the
two agree.
"""

from __future__ import annotations

from foundation.config import BatteryConfig

__all__ = ["POWER_TOLERANCE_MW", "SOE_TOLERANCE_MWH", "soe_after"]

SOE_TOLERANCE_MWH = 1e-6
"""Round-off absorbed at the energy limits (a state within it is set on the limit)."""
POWER_TOLERANCE_MW = 1e-6
"""Round-off absorbed at the power limits."""


def soe_after(spec: BatteryConfig, soe_mwh: float, power_mw: float, energy_hours: float) -> float:
    """State of energy after ``power_mw`` for ``energy_hours`` (no limit checks)."""
    if power_mw >= 0.0:
        return soe_mwh - power_mw * energy_hours / spec.discharge_efficiency
    return soe_mwh - power_mw * energy_hours * spec.charge_efficiency
