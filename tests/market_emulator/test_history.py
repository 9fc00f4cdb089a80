"""The history-anchored market: a hand-computed anchor and price impact, the no-battery
price equal to AEMO's RRP in every interval, and the anchored model a controller plans on
equal to the market's own clearing when its forecast is perfect."""

from __future__ import annotations

from datetime import datetime

import msgspec
import numpy as np
import pytest

from bidder.response import AnchoredStack
from foundation.config import load_config
from foundation.stack import anchor, sorted_shape
from gateway.messages import Bid
from market_emulator.clearing import clear
from market_emulator.dataset import load_dataset
from market_emulator.env import MarketEnv
from market_emulator.scenario import build_scenario
from tests.conftest import REPO

# The shape by hand: 100 MW at $10, 100 MW at $50 (two offers of one price), 100 MW at $300.
PRICES = np.array([300.0, 50.0, 10.0, 50.0])
MWS = np.array([100.0, 60.0, 100.0, 40.0])


def test_the_shape_merges_one_price_into_one_step():
    levels, ends = sorted_shape(PRICES, MWS)
    assert levels.tolist() == [10.0, 50.0, 300.0] and ends.tolist() == [100.0, 200.0, 300.0]


def test_anchor_by_hand():
    levels, ends = sorted_shape(PRICES, MWS)
    x_star, shift = anchor(levels, ends, np.array([55.0, 30.0, 5_000.0, -100.0]))
    # 55: nearest step $50 (100-200 MW), its middle 150 MW, shifted +5.
    # 30: $10 and $50 are as near: the cheaper. 5,000: the top step, +4,700. -100: the first.
    assert x_star.tolist() == [150.0, 50.0, 250.0, 50.0]
    assert shift.tolist() == [5.0, 20.0, 4_700.0, -110.0]


def test_price_impact_by_hand_through_the_market_and_the_model():
    """RRP $55: the others serve 150 MW on the shape shifted +$5. Selling 60 MW leaves them
    90 MW (the $10 step: $15); buying 60 adds to theirs (210 MW: the $300 step, $305);
    selling 160 leaves none to the others."""
    levels, ends = sorted_shape(PRICES, MWS)
    x_star, shift = anchor(levels, ends, 55.0)
    stack = np.clip(PRICES + shift, -1_000.0, 14_200.0)
    model = AnchoredStack(PRICES, MWS)
    demand = 1_000.0  # what the controller forecasts; the model reads only its difference
    expected = {0.0: 55.0, 60.0: 15.0, -60.0: 305.0, 49.0: 55.0, 51.0: 15.0, -150.0: 305.0,
                -151.0: 14_200.0}  # 300 MW used up exactly: its price; beyond: the cap
    for q, price in expected.items():
        market = clear(stack, MWS, float(x_star), bid_price_aud_per_mwh=-1_000.0 if q > 0 else
                       14_200.0, bid_power_mw=q, cap_aud_per_mwh=14_200.0,
                       floor_aud_per_mwh=-1_000.0)
        assert market.price_aud_per_mwh == pytest.approx(price), q
        got = model.prices(np.array([demand - q]), np.array([demand]), 14_200.0, -1_000.0,
                           np.array([55.0]))
        assert got[0] == pytest.approx(price), q
    # Selling more than the others serve: the battery is marginal at its own bid (floor).
    market = clear(stack, MWS, float(x_star), bid_price_aud_per_mwh=-1_000.0, bid_power_mw=160.0,
                   cap_aud_per_mwh=14_200.0, floor_aud_per_mwh=-1_000.0)
    assert market.price_aud_per_mwh == -1_000.0 and market.battery_dispatch_mw == 150.0


@pytest.fixture(scope="module")
def history_week():
    cfg = load_config(REPO / "configs" / "history.yaml")
    cfg = msgspec.structs.replace(
        cfg, data=msgspec.structs.replace(cfg.data, end=datetime(2018, 6, 9)),
        mpc=msgspec.structs.replace(cfg.mpc, forecast="seasonal_day"))
    return cfg, build_scenario(cfg)


def test_without_the_battery_every_interval_clears_at_the_rrp(history_week):
    cfg, s = history_week
    series = load_dataset(cfg.data.dataset).series(cfg.data.region, cfg.data.resolution_min)
    first = series.index_of(np.datetime64(cfg.data.start, "m"))
    n = s.n_intervals
    np.testing.assert_array_equal(s.no_battery_price_aud_per_mwh[:n],
                                  series.rrp_aud_per_mwh[first:first + n])
    env = MarketEnv(s)
    env.reset(seed=0)
    prices = []
    while not env.done:
        prices.append(env.step_bid(None).clearing.price_aud_per_mwh)
    np.testing.assert_array_equal(prices, s.no_battery_price_aud_per_mwh[:n])
    # The week has real variety: not a flat series the test would pass on trivially.
    assert s.no_battery_price_aud_per_mwh.max() - s.no_battery_price_aud_per_mwh.min() > 100


def test_the_anchored_model_on_a_perfect_forecast_is_the_market(history_week):
    _, s = history_week
    model = AnchoredStack(s.offer_price_aud_per_mwh, s.offer_mw)
    rng = np.random.default_rng(0)
    for t in rng.choice(s.n_intervals, 40, replace=False):
        cap, floor = float(s.cap_aud_per_mwh[t]), float(s.floor_aud_per_mwh[t])
        rrp = float(s.no_battery_price_aud_per_mwh[t])
        for q in (-300.0, -120.0, -1.0, 1.0, 37.5, 300.0):
            market = clear(*s.stack(int(t)), s.served_mw(int(t)),
                           bid_price_aud_per_mwh=floor if q > 0 else cap, bid_power_mw=q,
                           cap_aud_per_mwh=cap, floor_aud_per_mwh=floor)
            d = float(s.demand_mw[t])
            got = model.prices(np.array([d - q]), np.array([d]), cap, floor, np.array([rrp]))[0]
            assert got == pytest.approx(market.price_aud_per_mwh), (t, q)


def test_the_battery_moves_the_real_price_both_ways(history_week):
    """Selling never raises, buying never lowers the price; somewhere in the week 300 MW
    move it by more than $10 (the fleet's steps are not flat everywhere)."""
    _, s = history_week
    moved = 0.0
    for t in range(s.n_intervals):
        cap, floor = float(s.cap_aud_per_mwh[t]), float(s.floor_aud_per_mwh[t])
        base = float(s.no_battery_price_aud_per_mwh[t])
        sell = clear(*s.stack(t), s.served_mw(t), bid_price_aud_per_mwh=floor, bid_power_mw=300.0,
                     cap_aud_per_mwh=cap, floor_aud_per_mwh=floor).price_aud_per_mwh
        buy = clear(*s.stack(t), s.served_mw(t), bid_price_aud_per_mwh=cap, bid_power_mw=-300.0,
                    cap_aud_per_mwh=cap, floor_aud_per_mwh=floor).price_aud_per_mwh
        assert sell <= base + 1e-9 and buy >= base - 1e-9, t
        moved = max(moved, base - sell, buy - base)
    assert moved > 10.0


def test_a_bid_is_cleared_on_the_anchored_stack(history_week):
    _, s = history_week
    env = MarketEnv(s)
    env.reset(seed=0)
    t = 0
    out = env.step_bid(Bid(agent_id="battery", interval_id=t, price_aud_per_mwh=-1_000.0,
                                 power_mw=50.0))
    # Starts empty: a sale is infeasible and rejected; the interval still clears at the RRP.
    assert out.rejected is not None
    assert out.clearing.price_aud_per_mwh == s.no_battery_price_aud_per_mwh[0]
    out = env.step_bid(Bid(agent_id="battery", interval_id=1, price_aud_per_mwh=14_000.0,
                                 power_mw=-100.0))
    expected = clear(*s.stack(1), s.served_mw(1), bid_price_aud_per_mwh=14_000.0,
                     bid_power_mw=-100.0, cap_aud_per_mwh=float(s.cap_aud_per_mwh[1]),
                     floor_aud_per_mwh=float(s.floor_aud_per_mwh[1]))
    assert out.rejected is None
    assert out.clearing.price_aud_per_mwh == expected.price_aud_per_mwh
    assert out.no_battery_price_aud_per_mwh == s.no_battery_price_aud_per_mwh[1]
