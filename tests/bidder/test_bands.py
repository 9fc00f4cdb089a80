"""The exact MPC bidding in NEM bands (bidder.bands): its bids keep every rule over
whole trading days, its prices stay fixed within each, and what it earns against the
pair when the forecast is right."""

from __future__ import annotations

from datetime import datetime

import msgspec
import numpy as np
import pytest

from bidder.bands import day_prices
from foundation.bands import N_BANDS, trading_day


@pytest.mark.parametrize("forecast", [[30.0, 90.0, 60.0], [50.0], [14_000.0, 15_000.0],
                                      [-1_000.0, -990.0]])
def test_day_prices_increase_within_the_limits(forecast):
    for side in ("generation", "load"):
        p = day_prices(np.array(forecast), -1_000.0, 15_000.0, side)
        assert len(p) == N_BANDS and all(b > a for a, b in zip(p, p[1:]))
        assert -1_000.0 <= p[0] and p[-1] <= 15_000.0
    assert day_prices(np.array(forecast), -1_000.0, 15_000.0, "generation")[0] == -1_000.0
    assert day_prices(np.array(forecast), -1_000.0, 15_000.0, "load")[-1] == 15_000.0


def test_banded_mpc_keeps_the_rules_and_what_it_earns(paper_config):
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    cfg = msgspec.structs.replace(paper_config, data=msgspec.structs.replace(
        paper_config.data, end=datetime(2018, 6, 5)))  # three trading days and a bit
    scenario = build_scenario(cfg)
    pair = run_simulation(scenario, controller_for("mpc_dp_learned", scenario)).records
    ctrl = controller_for("mpc_dp_bands", scenario)
    bids = []
    original = ctrl.decide

    def spy(state, telemetry):
        out = original(state, telemetry)
        bids.append((state.interval_end, out.proposed))
        return out

    ctrl.decide = spy
    banded = run_simulation(scenario, ctrl).records
    assert sum(r.market_rejected for r in banded) == 0  # every bid kept the NEM's rules
    assert sum(r.violation_after_shield for r in banded) == 0
    days = {}
    for end, bid in bids:
        b = bid.bands
        assert b is not None and b.trading_day == trading_day(end)
        days.setdefault(b.trading_day, set()).add((b.generation_price_aud_per_mwh,
                                                   b.load_price_aud_per_mwh))
    assert len(days) >= 4 and all(len(prices) == 1 for prices in days.values())
    assert sum(bool(b.bands.rebid_reason) for _, b in bids) >= len(bids) - len(days)
    assert sum(max(b.bands.generation_mw) > 0 for _, b in bids) > 10  # it sold
    assert sum(max(b.bands.load_mw) > 0 for _, b in bids) > 10  # and bought
    # With the paper's perfect forecast, placed where they clear as predicted, the slices
    # earn what the pair does; placed at their value (the default), a few are priced
    # above the predicted price by the day's coarse bands and are not sold.
    ref = sum(r.revenue_aud for r in pair)
    valued = sum(r.revenue_aud for r in banded)
    near = controller_for("mpc_dp_bands", scenario)
    near.placement = "nearest"
    nearest = sum(r.revenue_aud for r in run_simulation(scenario, near).records)
    assert nearest == pytest.approx(ref, rel=0.01)
    assert 0.95 * ref < valued < ref


def test_banded_mpc_against_a_banded_fleet():
    """The other players banded too (configs/fleet.yaml: the real fleet's bid stack): the
    band bids clear against it, keep every rule, and the plant never breaks a limit."""
    from foundation.config import load_config
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation
    from tests.conftest import REPO

    cfg = load_config(REPO / "configs" / "fleet.yaml")
    cfg = msgspec.structs.replace(cfg, data=msgspec.structs.replace(
        cfg.data, end=cfg.data.start.replace(day=cfg.data.start.day + 2)))
    scenario = build_scenario(cfg)
    records = run_simulation(scenario, controller_for("mpc_dp_bands", scenario)).records
    assert sum(r.market_rejected for r in records) == 0
    assert sum(r.violation_after_shield for r in records) == 0
    assert sum(r.dispatched_power_mw != 0 for r in records) > 10
