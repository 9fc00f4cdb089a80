"""The price-maker-aware MPC on tiny markets worked out by hand, and the learned price
response converging to the true one on a fixed stack."""

from __future__ import annotations

import numpy as np
import pytest

from bidder.mpc import PriceTakerMPC
from bidder.price_maker import (
    KnownCurve,
    LearnedCurve,
    PriceMakerMPCController,
    merit_price,
)
from foundation.config import BatteryConfig, MPCConfig
from gateway.messages import MarketState, Telemetry
from market_emulator.clearing import clear

BATTERY = BatteryConfig(energy_capacity_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0)
H = 0.5  # 30-minute intervals
MPC = MPCConfig(regularization=0.0)


def linear_stack(base: float, slope: float, mw: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """1-MW offers priced base, base + slope, ...: the price at demand x is base + slope x."""
    return base + slope * np.arange(mw, dtype=float), np.ones(mw)


def state(prices, demand, t: int = 0, last: float | None = None) -> MarketState:
    return MarketState(market_id="m", interval_id=t, interval_end="2018-06-02T00:30:00",
                       interval_hours=H, step_of_day=t, steps_per_day=48,
                       price_forecast_aud_per_mwh=tuple(prices), demand_forecast_mw=tuple(demand),
                       last_clearing_price_aud_per_mwh=last, price_cap_aud_per_mwh=14200.0,
                       price_floor_aud_per_mwh=-1000.0)


def test_one_interval_sells_where_marginal_revenue_is_zero():
    # price = 100 - 0.5 q: revenue (100 - 0.5 q) q h is largest at q = 100 MW (not 300).
    mpc = PriceTakerMPC(BATTERY, H, MPC)
    plan = mpc.plan(np.array([100.0]), 1029.0, np.array([0.5]))
    assert plan.first_power_mw == pytest.approx(100.0, abs=1e-2)
    assert plan.objective_aud == pytest.approx((100 - 0.5 * 100) * 100 * H, rel=1e-4)
    taker = PriceTakerMPC(BATTERY, H, MPC).plan(np.array([100.0]), 1029.0)
    assert taker.first_power_mw == pytest.approx(300.0, abs=1e-2)  # blind to its impact


def test_buy_low_sell_high_with_impact_hand_computed():
    # Buy c at 20 + 0.1 c, sell c at 100 - 0.1 c: profit (80 c - 0.2 c^2) h, best c = 200.
    plan = PriceTakerMPC(BATTERY, H, MPC).plan(np.array([20.0, 100.0]), 0.0,
                                               np.array([0.1, 0.1]))
    np.testing.assert_allclose(plan.discharge_mw - plan.charge_mw, [-200.0, 200.0], atol=1e-2)
    assert plan.objective_aud == pytest.approx((80 * 200 - 0.2 * 200**2) * H, rel=1e-4)


def test_known_curve_slope_and_the_offer_that_clears_as_planned():
    price, mw = linear_stack(-200.0, 0.5)
    demand = 600.0  # no-battery price -200 + 0.5 x 600 = 100
    assert merit_price(price, mw, demand, 14200, -1000) == pytest.approx(100.0, abs=0.6)
    curve = KnownCurve(price, mw, window_mw=300.0)
    s = curve.slopes(state([100.0], [demand]))
    assert s[0] == pytest.approx(0.5, rel=1e-2)
    ctrl = PriceMakerMPCController(BATTERY, H, MPC, response=curve)
    tel = Telemetry(agent_id="battery", interval_id=-1, soe_mwh=1029.0, soe_min_mwh=0.0,
                    soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0)
    out = ctrl.decide(state([100.0], [demand]), tel)
    bid = out.proposed
    assert bid.power_mw == pytest.approx(100.0 / (2 * s[0]), rel=1e-3)  # q* = lambda / 2s
    # Cleared by the market's own engine, the whole offer is dispatched and the price
    # lands where the model said (within one 1-MW offer step).
    r = clear(price, mw, demand, bid_price_aud_per_mwh=bid.price_aud_per_mwh,
              bid_power_mw=bid.power_mw, cap_aud_per_mwh=14200, floor_aud_per_mwh=-1000)
    assert r.battery_dispatch_mw == pytest.approx(bid.power_mw)
    assert r.price_aud_per_mwh == pytest.approx(100.0 - 0.5 * bid.power_mw, abs=0.6)
    assert bid.price_aud_per_mwh < r.price_aud_per_mwh


def test_learned_curve_converges_to_the_true_slope_on_a_fixed_stack():
    rng = np.random.default_rng(0)
    price, mw = linear_stack(10.0, 0.05)
    curve = LearnedCurve()
    known = KnownCurve(price, mw, window_mw=300.0)
    errors = []
    for i in range(400):
        demand = float(rng.uniform(600, 2400))
        lam = merit_price(price, mw, demand, 14200, -1000)
        q = float(rng.uniform(-300, 300))
        r = clear(price, mw, demand, bid_price_aud_per_mwh=-1000.0 if q > 0 else 14200.0,
                  bid_power_mw=q, cap_aud_per_mwh=14200, floor_aud_per_mwh=-1000)
        curve.observe(lam, r.battery_dispatch_mw, r.price_aud_per_mwh)
        if i in (9, 49, 399):
            errors.append(abs(curve.slope(80.0) - 0.05))
    assert errors[-1] < 0.05 * 0.02  # within 2 % of the true slope
    assert errors[-1] <= errors[0]
    s_known = known.slopes(state([80.0], [1400.0]))[0]
    assert curve.slope(80.0) == pytest.approx(s_known, rel=0.02)


def test_learned_controller_reads_its_dispatch_from_its_state_of_energy():
    curve = LearnedCurve(min_samples=1)
    ctrl = PriceMakerMPCController(BATTERY, H, MPC, response=curve, name="mpc_pm_learned")
    tel = Telemetry(agent_id="battery", interval_id=-1, soe_mwh=500.0, soe_min_mwh=0.0,
                    soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0)
    ctrl.decide(state([100.0, 20.0], [1000.0, 1000.0]), tel)
    # It sold 120 MW for half an hour (60 MWh) and the price came out 12 below the forecast.
    tel2 = Telemetry(agent_id="battery", interval_id=0, soe_mwh=440.0, soe_min_mwh=0.0,
                     soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0)
    ctrl.decide(state([20.0, 100.0], [1000.0, 1000.0], t=1, last=88.0), tel2)
    assert curve.slope(100.0) == pytest.approx(12.0 / 120.0)
