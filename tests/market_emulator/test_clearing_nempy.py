"""Cross-check against an independent engine: nempy (UNSW-CEEM), an LP dispatch model.

On 1,000 random single-region stacks the price is the same, and the dispatch is the
same wherever no two offers tie at the marginal price (where they do, the LP may pick
any split; ours is pro rata).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from market_emulator.clearing import merit_order

nempy_markets = pytest.importorskip("nempy.markets")

CAP, FLOOR = 14500.0, -1000.0
STACKS = 1000
CHUNKS = 4


def nempy_clear(prices: np.ndarray, mws: np.ndarray, demand: float):
    units = [f"U{i}" for i in range(len(prices))]
    market = nempy_markets.SpotMarket(market_regions=["SA1"],
                                      unit_info=pd.DataFrame({"unit": units, "region": "SA1"}))
    market.set_unit_volume_bids(pd.DataFrame({"unit": units, "1": mws}))
    market.set_unit_price_bids(pd.DataFrame({"unit": units, "1": prices}))
    market.set_demand_constraints(pd.DataFrame({"region": ["SA1"], "demand": [demand]}))
    market.dispatch(energy_market_ceiling_price=CAP, energy_market_floor_price=FLOOR)
    price = float(market.get_energy_prices()["price"].iloc[0])
    d = market.get_unit_dispatch().set_index("unit")["dispatch"]
    return price, np.array([float(d.get(u, 0.0)) for u in units])


def random_stack(rng: np.random.Generator):
    n = int(rng.integers(2, 31))
    prices = np.round(rng.uniform(-100.0, 300.0, n), 2)
    if rng.random() < 0.3:  # some stacks with ties
        prices[rng.integers(0, n, n // 3 + 1)] = prices[0]
    mws = np.round(rng.uniform(1.0, 400.0, n), 1)
    demand = float(rng.uniform(0.02, 0.98) * mws.sum())
    return prices, mws, demand


@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_same_price_and_untied_dispatch_as_nempy(chunk):
    rng = np.random.default_rng(20180602 + chunk)
    compared_dispatch = 0
    for _ in range(STACKS // CHUNKS):
        prices, mws, demand = random_stack(rng)
        ours = merit_order(prices, mws, demand, CAP, FLOOR)
        price, dispatch = nempy_clear(prices, mws, demand)
        assert float(ours.price_aud_per_mwh) == pytest.approx(price, abs=1e-6)
        tied = np.count_nonzero(prices == ours.price_aud_per_mwh) > 1
        if not tied:
            np.testing.assert_allclose(ours.dispatch_mw, dispatch, atol=1e-5)
            compared_dispatch += 1
        else:
            assert dispatch.sum() == pytest.approx(demand, abs=1e-5)
    assert compared_dispatch > 0.5 * (STACKS // CHUNKS)
