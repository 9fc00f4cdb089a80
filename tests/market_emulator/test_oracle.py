"""The perfect-foresight oracle: equal to brute force on a tiny case, an upper bound for
the MPC, and converged in its grid."""

from __future__ import annotations

import itertools
from datetime import datetime

import msgspec
import numpy as np
import pytest

from market_emulator.oracle import _offsets, _rewards, oracle_value, solve_oracle
from market_emulator.scenario import build_scenario


@pytest.fixture(scope="module")
def tiny(paper_config):
    cfg = msgspec.structs.replace(
        paper_config,
        data=msgspec.structs.replace(paper_config.data, end=datetime(2018, 6, 2, 3, 0)),  # 7
        battery=msgspec.structs.replace(paper_config.battery, energy_capacity_mwh=20.0,
                                        max_discharge_mw=20.0, max_charge_mw=20.0))
    return build_scenario(cfg)


def test_equals_brute_force_over_every_path(tiny) -> None:
    step = 5.0
    value, path, earned = oracle_value(tiny, step)
    assert earned.sum() == pytest.approx(value, rel=1e-12)
    j, power = _offsets(tiny, step)
    rewards = [_rewards(tiny, t, power) for t in range(tiny.n_intervals)]
    best = -np.inf
    for choice in itertools.product(range(len(j)), repeat=tiny.n_intervals):
        s, total = 0, 0.0
        for t, c in enumerate(choice):
            s += j[c]
            if not 0 <= s <= 4 or not np.isfinite(rewards[t][c]):
                break
            total += rewards[t][c]
        else:
            best = max(best, total)
    assert value == pytest.approx(best, rel=1e-12)
    # The returned path earns the value under the market's own clearing.
    from market_emulator.clearing import clear

    earned = 0.0
    for t, p in enumerate(path):
        r = clear(tiny.offer_price_aud_per_mwh, tiny.offer_mw, float(tiny.demand_mw[t]),
                  bid_price_aud_per_mwh=float(tiny.floor_aud_per_mwh[t]) if p > 0 else 1e9
                  if p < 0 else None, bid_power_mw=float(p),
                  cap_aud_per_mwh=float(tiny.cap_aud_per_mwh[t]),
                  floor_aud_per_mwh=float(tiny.floor_aud_per_mwh[t]))
        earned += r.price_aud_per_mwh * r.battery_dispatch_mw * tiny.interval_hours
    assert earned == pytest.approx(value, rel=1e-9)


def test_bounds_the_mpc_and_converges(paper_config) -> None:
    from pricemaker.simulate import controller_for, run_simulation

    cfg = msgspec.structs.replace(
        paper_config, data=msgspec.structs.replace(paper_config.data, end=datetime(2018, 6, 9)))
    scenario = build_scenario(cfg)
    oracle = solve_oracle(scenario)
    assert oracle.soe_step_mwh == pytest.approx(1029.0 / 1648)
    mpc = run_simulation(scenario, controller_for("mpc", scenario))
    assert oracle.revenue_aud > mpc.summary["revenue_aud"]
    assert oracle.revenue_path_aud.sum() == pytest.approx(oracle.revenue_aud)
    assert oracle.grid_change < 0.005
