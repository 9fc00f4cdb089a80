"""The perfect-foresight price-maker optimum: an upper bound for any bidder.

The oracle knows the demand and every offer of every interval, and chooses the battery's
dispatched MW directly; the market's own rules then set the price (a discharge of p MW
is an offer at the floor, so the others serve demand - p; a charge of p MW is added to
the demand; a charge the offers cannot serve is not allowed). Dynamic programming on a
state-of-energy grid of ``soe_step_mwh``:

    V_t(s) = max_{s'} [ price_t(p) x p x interval hours + V_t+1(s') ],
    p = the power that moves s to s' in one interval (within the power limits),
    V_T = 0 (energy left at the end is worth nothing).

:func:`solve_oracle` also reports the value at half the step, so that callers can check
the grid is fine enough (the trainer issue asks for under 0.5 % change).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from market_emulator.clearing import merit_order
from market_emulator.scenario import Scenario

__all__ = ["OracleResult", "oracle_value", "solve_oracle"]


@dataclass(frozen=True)
class OracleResult:
    revenue_aud: float
    revenue_per_day_aud: float
    soe_step_mwh: float
    half_step_revenue_aud: float
    """The same optimum on a grid twice as fine."""
    power_mw: np.ndarray
    """The optimal dispatch per interval (+ discharge, - charge), on the coarser grid."""

    @property
    def grid_change(self) -> float:
        """Relative change of the value when the grid step is halved."""
        return abs(self.half_step_revenue_aud - self.revenue_aud) / max(
            abs(self.half_step_revenue_aud), 1.0)


def _offsets(scenario: Scenario, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid offsets j (s' = s + j step) reachable in one interval, and their power MW."""
    b = scenario.config.battery
    h = scenario.energy_hours
    j_max = int(math.floor(b.max_charge_mw * h * b.charge_efficiency / step + 1e-9))
    j_min = -int(math.floor(b.max_discharge_mw * h / b.discharge_efficiency / step + 1e-9))
    j = np.arange(j_min, j_max + 1)
    delta = j * step
    power = np.where(delta > 0, -delta / (h * b.charge_efficiency),
                     -delta * b.discharge_efficiency / h)
    return j, power


def _rewards(scenario: Scenario, t: int, power: np.ndarray) -> np.ndarray:
    """Revenue of each power of ``power`` in interval t under the market's rules."""
    s = scenario
    k = power.size
    gen = np.maximum(power, 0.0)
    load = np.maximum(-power, 0.0)
    floor, cap = float(s.floor_aud_per_mwh[t]), float(s.cap_aud_per_mwh[t])
    prices = np.broadcast_to(np.append(s.offer_price_aud_per_mwh, floor), (k, s.offer_mw.size + 1))
    mws = np.concatenate([np.broadcast_to(s.offer_mw, (k, s.offer_mw.size)), gen[:, None]], axis=1)
    result = merit_order(prices, mws, s.demand_mw[t] + load, cap, floor)
    revenue = result.price_aud_per_mwh * power * s.interval_hours
    infeasible = (result.unserved_mw > 1e-9) & (load > 0)
    return np.where(infeasible, -np.inf, revenue)


def oracle_value(scenario: Scenario, soe_step_mwh: float) -> tuple[float, np.ndarray]:
    """The optimal revenue (AUD) on one grid, and the optimal dispatch."""
    b = scenario.config.battery
    n = int(round((b.energy_capacity_mwh - b.soe_min_mwh) / soe_step_mwh)) + 1
    step = (b.energy_capacity_mwh - b.soe_min_mwh) / (n - 1)
    j, power = _offsets(scenario, step)
    T = scenario.n_intervals
    value = np.zeros(n)
    choice = np.zeros((T, n), dtype=np.int16)
    for t in range(T - 1, -1, -1):
        r = _rewards(scenario, t, power)
        best = np.full(n, -np.inf)
        arg = np.zeros(n, dtype=np.int16)
        for idx, (jj, rr) in enumerate(zip(j, r, strict=True)):
            if not np.isfinite(rr):
                continue
            lo, hi = max(0, -jj), min(n, n - jj)
            cand = rr + value[lo + jj:hi + jj]
            better = cand > best[lo:hi]
            best[lo:hi] = np.where(better, cand, best[lo:hi])
            arg[lo:hi] = np.where(better, idx, arg[lo:hi])
        value, choice[t] = best, arg
    s0 = int(round((b.initial_soe_mwh - b.soe_min_mwh) / step))
    path = np.zeros(T)
    s = s0
    for t in range(T):
        idx = int(choice[t, s])
        path[t] = power[idx]
        s += int(j[idx])
    return float(value[s0]), path


def solve_oracle(scenario: Scenario, soe_step_mwh: float = 5.0) -> OracleResult:
    revenue, path = oracle_value(scenario, soe_step_mwh)
    half, _ = oracle_value(scenario, soe_step_mwh / 2)
    return OracleResult(revenue_aud=revenue, revenue_per_day_aud=revenue / scenario.days,
                        soe_step_mwh=soe_step_mwh, half_step_revenue_aud=half, power_mw=path)
