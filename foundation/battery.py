"""The battery's physics, spelt once: the plant applies it, every planner plans with it,
the shield and the market check bids against it, and the oracle searches with it.

Sign convention: ``power_mw`` > 0 discharges (generation), < 0 charges (consumption).
Over one interval of ``energy_hours``:

    discharge p > 0:  soe <- soe - p * energy_hours / discharge_efficiency
    charge    p < 0:  soe <- soe + |p| * energy_hours * charge_efficiency

The paper's eq. 5 multiplies discharge by the efficiency; dividing is the physics (a
battery withdraws more than it delivers). With efficiency 1, the paper's setting, the
two agree.

Each function takes floats or arrays (vectorised with NumPy) and computes exactly the
expressions above in the same order for both, so a planner's grid, the plant's state and
the shield's check agree to the last bit.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from foundation.config import BatteryConfig
from gateway.messages import Telemetry

__all__ = ["POWER_TOLERANCE_MW", "SOE_TOLERANCE_MWH", "dispatch_for", "grid_moves",
           "power_range", "power_range_now", "soe_after"]

SOE_TOLERANCE_MWH = 1e-6
"""Round-off absorbed at the energy limits (a state within it is set on the limit)."""
POWER_TOLERANCE_MW = 1e-6
"""Round-off absorbed at the power limits."""


def soe_after(spec: BatteryConfig, soe_mwh, power_mw, energy_hours: float):
    """State of energy (MWh) after ``power_mw`` for ``energy_hours`` (no limit checks). A
    float for floats, an array where either is an array."""
    if np.ndim(power_mw) == 0 and np.ndim(soe_mwh) == 0:  # (the plant's and shield's path)
        if power_mw >= 0.0:
            return soe_mwh - power_mw * energy_hours / spec.discharge_efficiency
        return soe_mwh - power_mw * energy_hours * spec.charge_efficiency
    p = np.asarray(power_mw, dtype=float)
    return np.where(p >= 0, soe_mwh - p * energy_hours / spec.discharge_efficiency,
                    soe_mwh - p * energy_hours * spec.charge_efficiency)


def dispatch_for(spec: BatteryConfig, delta_soe_mwh, energy_hours: float):
    """The power (MW, + discharge) that changes the state of energy by ``delta_soe_mwh``
    in one interval: :func:`soe_after` inverted (a planner reads its own dispatch back
    from the plant's telemetry with it)."""
    if np.ndim(delta_soe_mwh) == 0:
        d = float(delta_soe_mwh)
        return (-d * spec.discharge_efficiency / energy_hours if d < 0
                else -d / (spec.charge_efficiency * energy_hours))
    d = np.asarray(delta_soe_mwh, dtype=float)
    return np.where(d < 0, -d * spec.discharge_efficiency / energy_hours,
                    -d / (spec.charge_efficiency * energy_hours))


def grid_moves(spec: BatteryConfig, energy_hours: float,
               step_mwh: float) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The moves of one interval on a state-of-energy grid of ``step_mwh``: the offsets
    j (s' = s + j step; + charges, - discharges) within the power limits, and the power
    (MW) of each (what the dynamic-programming planner and the oracle search over)."""
    up = int(math.floor(spec.max_charge_mw * energy_hours * spec.charge_efficiency
                        / step_mwh + 1e-9))
    down = int(math.floor(spec.max_discharge_mw * energy_hours / spec.discharge_efficiency
                          / step_mwh + 1e-9))
    offsets = np.arange(-down, up + 1)
    # (the integer offset negated first: the idle move is +0.0 MW, not -0.0)
    power = np.where(offsets > 0, -offsets * step_mwh / (energy_hours * spec.charge_efficiency),
                     -offsets * step_mwh * spec.discharge_efficiency / energy_hours)
    return offsets, power


def power_range(spec: BatteryConfig, soe_mwh: float, energy_hours: float, *,
                soe_min_mwh: float | None = None, soe_max_mwh: float | None = None,
                max_discharge_mw: float | None = None,
                max_charge_mw: float | None = None) -> tuple[float, float]:
    """``(most discharge MW, most charge MW)`` this interval from ``soe_mwh``, both >= 0:
    the power limits and the energy left to each end. The limits default to ``spec``'s;
    a bidder passes the plant's own (its telemetry)."""
    lo = spec.soe_min_mwh if soe_min_mwh is None else soe_min_mwh
    hi = spec.energy_capacity_mwh if soe_max_mwh is None else soe_max_mwh
    dis = spec.max_discharge_mw if max_discharge_mw is None else max_discharge_mw
    chg = spec.max_charge_mw if max_charge_mw is None else max_charge_mw
    return (min(dis, max(soe_mwh - lo, 0.0) * spec.discharge_efficiency / energy_hours),
            min(chg, max(hi - soe_mwh, 0.0) / (spec.charge_efficiency * energy_hours)))



def power_range_now(spec: BatteryConfig, telemetry: Telemetry,
                    energy_hours: float) -> tuple[float, float]:
    """:func:`power_range` with the plant's own state and limits, as its telemetry reports
    them: what a bidder can offer this interval."""
    t = telemetry
    return power_range(spec, t.soe_mwh, energy_hours, soe_min_mwh=t.soe_min_mwh,
                       soe_max_mwh=t.soe_max_mwh, max_discharge_mw=t.max_discharge_mw,
                       max_charge_mw=t.max_charge_mw)
