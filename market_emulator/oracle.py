"""The perfect-foresight price-maker optimum: an upper bound for any bidder.

The oracle knows the demand and every offer of every interval, and chooses the battery's
dispatched MW directly; the market's own rules then set the price (a discharge of p MW
is an offer at the floor, so the others serve demand - p; a charge of p MW is added to
the demand; a charge the offers cannot serve is not allowed). Dynamic programming on a
state-of-energy grid of ``soe_step_mwh``:

    V_t(s) = max_{s'} [ price_t(p) x p x interval hours + V_t+1(s') ],
    p = the power that moves s to s' in one interval (within the power limits),
    V_T = 0 (energy left at the end is worth nothing).

The grid is relative to the battery (``cells`` over its range: 1,648 by default, 0.625
MWh for the paper's 1,029 MWh), so that the cost is the same for any size and duration.
:func:`solve_oracle` also solves on a grid half as fine (twice the step) and reports how
much that changes the value: its error, roughly, is less than that change. A controller
whose dispatch is finer than the grid's can come within that error of the oracle, or
beyond it by as much.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from foundation.battery import grid_moves
from market_emulator.clearing import merit_order
from market_emulator.scenario import Scenario

__all__ = ["DEFAULT_CELLS", "OracleResult", "oracle_value", "solve_oracle"]


DEFAULT_CELLS = 1648
"""Grid cells over the battery's range (0.625 MWh for the paper's battery)."""


@dataclass(frozen=True)
class OracleResult:
    revenue_aud: float
    revenue_per_day_aud: float
    soe_step_mwh: float
    coarse_revenue_aud: float
    """The same optimum on a grid with twice the step."""
    power_mw: np.ndarray
    """The optimal dispatch per interval (+ discharge, - charge)."""
    revenue_path_aud: np.ndarray
    """The revenue of that dispatch in each interval (sums to ``revenue_aud``)."""

    @property
    def grid_change(self) -> float:
        """Relative change of the value from the coarser grid to this one."""
        return abs(self.revenue_aud - self.coarse_revenue_aud) / max(abs(self.revenue_aud), 1.0)


def _offsets(scenario: Scenario, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid offsets j (s' = s + j step) reachable in one interval, and their power MW."""
    return grid_moves(scenario.config.battery, scenario.energy_hours, step)


def _rewards(scenario: Scenario, t: int, power: np.ndarray) -> np.ndarray:
    """Revenue of each power of ``power`` in interval t under the market's rules."""
    s = scenario
    k = power.size
    gen = np.maximum(power, 0.0)
    load = np.maximum(-power, 0.0)
    floor, cap = float(s.floor_aud_per_mwh[t]), float(s.cap_aud_per_mwh[t])
    offer_price, offer_mw = s.stack(t)
    prices = np.broadcast_to(np.append(offer_price, floor), (k, offer_mw.size + 1))
    mws = np.concatenate([np.broadcast_to(offer_mw, (k, offer_mw.size)), gen[:, None]], axis=1)
    result = merit_order(prices, mws, s.served_mw(t) + load, cap, floor)
    revenue = result.price_aud_per_mwh * power * s.interval_hours
    infeasible = (result.unserved_mw > 1e-9) & (load > 0)
    return np.where(infeasible, -np.inf, revenue)


def oracle_value(scenario: Scenario, soe_step_mwh: float) -> tuple[float, np.ndarray, np.ndarray]:
    """The optimal revenue (AUD) on one grid, the optimal dispatch and its revenue per
    interval."""
    b = scenario.config.battery
    n = int(round((b.energy_capacity_mwh - b.soe_min_mwh) / soe_step_mwh)) + 1
    step = (b.energy_capacity_mwh - b.soe_min_mwh) / (n - 1)
    j, power = _offsets(scenario, step)
    lo, hi = int(-j[0]), int(j[-1])
    T = scenario.n_intervals
    value = np.zeros(n)
    padded = np.full(n + lo + hi, -np.inf)
    # windows[s, a] = padded[s + a] = V[s + j[a]]: one view, refreshed with ``padded``.
    windows = np.lib.stride_tricks.sliding_window_view(padded, j.size)
    total = np.empty(windows.shape)
    choice = np.zeros((T, n), dtype=np.int16)
    rewards = np.zeros((T, j.size))
    for t in range(T - 1, -1, -1):
        rewards[t] = _rewards(scenario, t, power)
        padded[lo:lo + n] = value
        np.add(windows, rewards[t], out=total)
        choice[t] = np.argmax(total, axis=1)  # the first best: the smallest move on ties
        value = total[np.arange(n), choice[t]]
    s0 = int(round((b.initial_soe_mwh - b.soe_min_mwh) / step))
    path = np.zeros(T)
    earned = np.zeros(T)
    s = s0
    for t in range(T):
        idx = int(choice[t, s])
        path[t] = power[idx]
        earned[t] = rewards[t, idx]
        s += int(j[idx])
    return float(value[s0]), path, earned


def solve_oracle(scenario: Scenario, soe_step_mwh: float | None = None) -> OracleResult:
    """The optimum on the grid of ``soe_step_mwh`` (None: ``DEFAULT_CELLS`` over the
    battery's range), and on one twice as coarse for the grid's error."""
    b = scenario.config.battery
    step = soe_step_mwh or (b.energy_capacity_mwh - b.soe_min_mwh) / DEFAULT_CELLS
    revenue, path, earned = oracle_value(scenario, step)
    coarse, _, _ = oracle_value(scenario, 2 * step)
    return OracleResult(revenue_aud=revenue, revenue_per_day_aud=revenue / scenario.days,
                        soe_step_mwh=step, coarse_revenue_aud=coarse, power_mw=path,
                        revenue_path_aud=earned)
