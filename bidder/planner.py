"""The exact price-maker planner: dynamic programming over the horizon on a
state-of-energy grid, against any price response (:mod:`bidder.response`), concave or not.

A merit order is a step function, so the revenue of a dispatch q, q P(D - q) h, jumps at
every step: no concave model (the secant QP of :mod:`bidder.price_maker`) can plan on it
exactly. Dynamic programming does not need concavity:

    V_K(s) = terminal(s)                                    (0: energy left is worth nothing)
    V_k(s) = max_j [ r_k(p_j) + V_k+1(s + j step) ]         k = K-1 .. 1
    first step: max_p [ r_0(p) + V_1(soe - energy(p)) ]     (V_1 interpolated on the grid)

with r_k(p) = p P_k(D_k - p) x interval hours. For k >= 1 the actions are the moves
between grid points within the power limits (exact on the grid: a test checks it against
brute force over every path). The first step, the only one applied, is chosen from a fine
set of powers (every ``first_step_mw``) and every breakpoint of the response (the MW that
keeps a step's price: where the best dispatch of a step lies), from the plant's actual
state of energy; the value of the state it leads to is interpolated between grid points.

Sizes: the grid has ``cells`` + 1 points (200 by default: 5.1 MWh for the paper's 1,029
MWh battery), so the cost is about (cells + 1) x actions x horizon, a few hundred
thousand additions and maxima per plan, vectorised by numpy (one call each per step).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from bidder.response import ResponseModel
from foundation.battery import grid_moves, soe_after
from foundation.config import BatteryConfig

__all__ = ["DPPlan", "DPPlanner"]

_SOE_TOL = 1e-9


@dataclass(frozen=True)
class DPPlan:
    first_power_mw: float
    """The dispatch to bid for: + discharge, - charge."""
    predicted_price_aud_per_mwh: float
    """The modelled clearing price with that dispatch."""
    predicted_revenue_aud: float
    """Its modelled revenue this interval."""
    value_aud: float
    """Modelled revenue of the whole plan (this interval and the rest of the horizon,
    plus the terminal value)."""
    grid_mwh: np.ndarray
    """The state-of-energy grid."""
    value_next_aud: np.ndarray
    """V_1 on the grid: the modelled value of each state after this interval."""


class DPPlanner:
    """One battery's planner (grid and action set are built once)."""

    def __init__(self, battery: BatteryConfig, energy_hours: float, interval_hours: float, *,
                 cells: int = 200, first_step_mw: float = 0.5):
        b = self.battery = battery
        self.energy_hours = h = energy_hours
        self.interval_hours = interval_hours
        self.first_step_mw = first_step_mw
        span = b.energy_capacity_mwh - b.soe_min_mwh
        self.grid = b.soe_min_mwh + span * np.arange(cells + 1) / cells
        step = span / cells
        self.offsets, self.powers = grid_moves(b, h, step)
        """Grid moves of one interval (+ charges, - discharges) and the power (MW, +
        discharge) of each."""
        down, up = -int(self.offsets[0]), int(self.offsets[-1])
        self._pad = (down, up)
        self._padded = np.full(cells + 1 + down + up, -np.inf)
        # windows[s, a] = padded[s + a] = V[s + offsets[a]]: a view, updated with ``padded``.
        self._windows = np.lib.stride_tricks.sliding_window_view(self._padded, self.offsets.size)
        self._sum = np.empty_like(self._windows)
        fine = np.arange(-b.max_charge_mw, b.max_discharge_mw + 1e-9, first_step_mw)
        self._fine = np.unique(np.concatenate([fine, [0.0, -b.max_charge_mw, b.max_discharge_mw]]))

    def soe_after(self, soe_mwh: float | np.ndarray, power_mw: np.ndarray) -> np.ndarray:
        return np.asarray(soe_after(self.battery, soe_mwh, np.asarray(power_mw, float),
                                    self.energy_hours))

    def values_after(self, plan: DPPlan, soe_mwh: float,
                     power_mw: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Candidate dispatches of this interval (the fine powers, every ``first_step_mw``,
        by default) and the plan's V1 of the state each leads to (-inf where it leaves the
        battery's limits): what an offer curve is built from (:mod:`bidder.curve`)."""
        b = self.battery
        cand = self._fine if power_mw is None else np.asarray(power_mw, float)
        after = self.soe_after(soe_mwh, cand)
        ok = (after >= b.soe_min_mwh - _SOE_TOL) & (after <= b.energy_capacity_mwh + _SOE_TOL)
        v = np.interp(np.clip(after, self.grid[0], self.grid[-1]), self.grid,
                      plan.value_next_aud)
        return cand, np.where(ok, v, -np.inf)

    def scenario_points(self, plan: DPPlan, soe_mwh: float, response: ResponseModel,
                        demand_mw: float, cap: float, floor: float, forecast_price: float,
                        levels_aud_per_mwh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each price level the market may turn out at (the anchor of an anchored
        response), the dispatch that earns the most against the response at that level
        with the plan's V1 after it, and the price it clears at: ``(MW, $/MWh)`` per
        level. The candidates are the fine powers and the breakpoints of the response at
        the forecast, so the forecast's own level gives the plan's first step."""
        cand = self.first_candidates(response, demand_mw, forecast_price)
        q, v = self.values_after(plan, soe_mwh, cand)
        levels = np.asarray(levels_aud_per_mwh, float)[:, None]
        d = np.full_like(levels, demand_mw)
        price = response.prices(d - q[None, :], d, np.full_like(levels, cap),
                                np.full_like(levels, floor), levels)
        total = price * q[None, :] * self.interval_hours + v[None, :]
        unserved = (d - q[None, :] > response.served_limit_mw() + 1e-9) & (q[None, :] < 0)
        total = np.where(unserved, -np.inf, total)
        best = np.argmax(total, axis=1)
        rows = np.arange(levels.shape[0])
        return q[best], price[rows, best]

    def rewards(self, response: ResponseModel, demand_mw: np.ndarray, cap: np.ndarray,
                floor: np.ndarray, powers: np.ndarray,
                forecast_price: np.ndarray | None = None) -> np.ndarray:
        """r[k, a]: modelled revenue (AUD) of power a in step k; -inf where a purchase
        would leave demand unserved."""
        d = np.asarray(demand_mw, float)[:, None]
        x = d - powers[None, :]
        price = response.prices(x, d, np.asarray(cap, float)[:, None],
                                np.asarray(floor, float)[:, None],
                                None if forecast_price is None
                                else np.asarray(forecast_price, float)[:, None])
        r = powers[None, :] * price * self.interval_hours
        unserved = (x > response.served_limit_mw() + 1e-9) & (powers[None, :] < 0)
        return np.where(unserved, -np.inf, r)

    def first_candidates(self, response: ResponseModel, demand_mw: float,
                         forecast_price: float | None = None) -> np.ndarray:
        """The fine powers and every breakpoint of the response within the power limits."""
        b = self.battery
        sell_x, buy_x = response.breakpoints(demand_mw, forecast_price)
        sells = demand_mw - np.asarray(sell_x)
        buys = demand_mw - np.asarray(buy_x)
        cand = np.concatenate([self._fine, sells[(sells > 0) & (sells <= b.max_discharge_mw)],
                               buys[(buys < 0) & (buys >= -b.max_charge_mw)]])
        return np.unique(cand)

    def plan(self, soe_mwh: float, demand_mw: np.ndarray, cap: np.ndarray, floor: np.ndarray,
             response: ResponseModel,
             terminal: Callable[[np.ndarray], np.ndarray] | None = None,
             first_step: Literal["fine", "grid"] = "fine",
             price_forecast: np.ndarray | None = None,
             price_scenarios: np.ndarray | None = None,
             persistence: float = 1.0) -> DPPlan:
        """The best first step over the horizon ``demand_mw`` (index 0: this interval).
        ``first_step="grid"`` chooses it among the grid moves only (from a state on the
        grid, the plan is then the exact optimum over grid paths: the tests' brute force).
        ``price_forecast``: the horizon's price forecast, for a response anchored on it.

        ``price_scenarios`` (N, horizon), for a response anchored on the price: a
        two-stage stochastic program. The first stage is this interval's dispatch; the
        rest of the horizon is each scenario's recourse, planned on its own path, and V_1
        is their mean:

            V_k^w(s) = max_j [ r_k(p_j; scenario w) + V_k+1^w(s + j step) ]   per scenario
            V_1(s)   = mean over w of V_1^w(s)

        so the energy kept for a spike that comes in one scenario in ten is worth a tenth
        of what that spike pays, which a plan on one path cannot see. (The recourse knows
        its scenario's future: it overstates the value of flexibility a little; treating
        each step's price as independent of the others instead overstates a spike's
        value a lot, as a spike that lasts an hour on one day in sixteen becomes one
        that may come at any interval: measured worse, docs/history.md.) The first step
        maximises its expected revenue over the scenarios plus V_1. The recourse is in
        float32 (for speed): one scenario equal to ``price_forecast`` is that plan to
        float32's precision."""
        K = len(demand_mw)
        n = self.grid.size
        lo, hi = self._pad
        V = np.zeros(n) if terminal is None else np.asarray(terminal(self.grid), float)
        pf = None if price_forecast is None else np.asarray(price_forecast, float)
        ps = None if price_scenarios is None else np.asarray(price_scenarios, float)
        if ps is not None and (ps.ndim != 2 or ps.shape[1] < K):
            raise ValueError(f"price_scenarios must be (scenarios, >= {K}), got {ps.shape}")
        if K > 1 and ps is None:
            r = self.rewards(response, demand_mw[1:], cap[1:], floor[1:], self.powers,
                             None if pf is None else pf[1:])
            for k in range(K - 2, -1, -1):  # r[k] is step k + 1 of the horizon
                self._padded[lo:lo + n] = V
                np.add(self._windows, r[k], out=self._sum)
                V = self._sum.max(axis=1)
        elif K > 1:
            assert ps is not None
            m = ps.shape[0]
            tile = (lambda x: np.tile(np.asarray(x, float)[1:K], m))
            r = self.rewards(response, tile(demand_mw), tile(cap), tile(floor), self.powers,
                             ps[:, 1:K].ravel()).reshape(m, K - 1, -1)
            # In float32 (half the memory traffic of float64: values to about 0.1 AUD in
            # a million; 33 ms -> 18 ms a plan at 32 scenarios, H = 48: make bench), every
            # move at once through one (scenario, move, state) view of the padded values
            # (a 59-call loop over the moves before: the same sums and an exact max, the
            # same bits, tested).
            f32 = np.float32
            r32 = r.astype(f32)
            padded = np.full((m, self._padded.size), -np.inf, dtype=f32)
            s0, s1 = padded.strides
            moves = np.lib.stride_tricks.as_strided(
                padded, shape=(m, self.offsets.size, n), strides=(s0, s1, s1),
                writeable=False)  # moves[w, j, s] = padded[w, s + j]
            summed = np.empty((m, self.offsets.size, n), f32)
            Vs = np.repeat(V.astype(f32)[None, :], m, axis=0)
            out = np.empty((m, n), f32)
            rho = float(persistence)
            for k in range(K - 2, -1, -1):
                padded[:, lo:lo + n] = (Vs if rho == 1.0
                                        else rho * Vs + (1.0 - rho) * Vs.mean(axis=0))
                np.add(moves, r32[:, k][:, :, None], out=summed)
                np.maximum.reduce(summed, axis=1, out=out)
                Vs, out = out, Vs
            V = Vs.mean(axis=0, dtype=np.float64)
        # The first step, from the plant's own state of energy.
        cand = (self.powers if first_step == "grid"
                else self.first_candidates(response, float(demand_mw[0]),
                                           None if pf is None else float(pf[0])))
        # This interval's price anchor: each scenario's (its expectation is what counts),
        # or the forecast's alone (a mean over one row is that row, bit for bit).
        anchor = ps[:, 0] if ps is not None else (None if pf is None else pf[:1])
        return self.first_step(V, soe_mwh, response, float(demand_mw[0]), float(cap[0]),
                               float(floor[0]), anchor, cand)

    def first_step(self, value_next_aud: np.ndarray, soe_mwh: float,
                   response: ResponseModel, demand_mw: float, cap: float, floor: float,
                   anchor: np.ndarray | None, candidates: np.ndarray) -> DPPlan:
        """The best of ``candidates`` (MW) this interval from ``soe_mwh``: its expected
        revenue over the ``anchor`` prices (None: the response's own) plus
        ``value_next_aud`` (V1 on the grid) of the state it leads to."""
        b, V, cand = self.battery, value_next_aud, candidates
        after = self.soe_after(soe_mwh, cand)
        ok = (after >= b.soe_min_mwh - _SOE_TOL) & (after <= b.energy_capacity_mwh + _SOE_TOL)
        m0 = 1 if anchor is None else anchor.size
        d0, cap0, floor0 = (np.full(m0, x) for x in (demand_mw, cap, floor))
        r0 = self.rewards(response, d0, cap0, floor0, cand, anchor).mean(axis=0)
        total = np.where(ok, r0 + np.interp(np.clip(after, self.grid[0], self.grid[-1]),
                                            self.grid, V), -np.inf)
        best = int(np.argmax(total))
        if not np.isfinite(total[best]):  # idling is always feasible; only round-off gets here
            best = int(np.flatnonzero(cand == 0.0)[0])
            total[best] = r0[best] + float(np.interp(soe_mwh, self.grid, V))
        p = float(cand[best])
        # The price it would clear at (over scenarios, their mean).
        price = float(np.mean(response.prices(d0 - p, d0, cap0, floor0, anchor)))
        return DPPlan(first_power_mw=p, predicted_price_aud_per_mwh=price,
                      predicted_revenue_aud=float(r0[best]), value_aud=float(total[best]),
                      grid_mwh=self.grid, value_next_aud=V)
