"""The offer curve at the value of stored energy: hand-computed envelopes, the argmax at
every price, cleared by the market's own clearing, the NEM-free rules of a curve, the
shield's cut, and the curve against the pair on a whole scenario."""

from __future__ import annotations

from datetime import datetime

import msgspec
import numpy as np
import pytest

from bidder.curve import ValueCurve, curve_bands, value_curve
from foundation.bands import MAX_CURVE_STEPS, check_bands
from foundation.config import BatteryConfig
from gateway.messages import Bid, MarketState, Telemetry
from market_emulator.clearing import clear_bands

H = 0.5
FLOOR, CAP = -1000.0, 14_200.0


def _argmax(q: np.ndarray, v: np.ndarray, p: float) -> float:
    """Brute force: the largest q among those that earn the most at p."""
    f = p * q * H + v
    best = f.max()
    return float(q[f >= best - 1e-9 * max(1.0, abs(best))].max())


def test_a_hand_computed_envelope() -> None:
    # Three dispatches, each a line in the price p: buy 100 MW (-50 p + 9,000: the energy
    # bought is worth 9,000 later), idle (7,000), sell 100 MW (50 p + 2,000).
    q = np.array([-100.0, 0.0, 100.0])
    v = np.array([9_000.0, 7_000.0, 2_000.0])
    c = value_curve(q, v, H)
    # idle overtakes buying where -50 p + 9,000 = 7,000: p = 40; selling overtakes idle
    # where 50 p + 2,000 = 7,000: p = 100.
    assert c.power_mw.tolist() == [-100.0, 0.0, 100.0]
    assert c.price_aud_per_mwh.tolist() == [40.0, 100.0]
    assert (c.at(39.99), c.at(40.0), c.at(99.0), c.at(100.0)) == (-100.0, 0.0, 0.0, 100.0)


def test_a_dominated_dispatch_is_never_on_the_curve() -> None:
    # Selling 50 MW (25 p + 3,000) overtakes buying 100 (-50 p + 9,000) only at $80, but
    # selling 100 (50 p + 2,000) overtakes it at $40: it is never on top.
    q = np.array([-100.0, 50.0, 100.0, 20.0])
    v = np.array([9_000.0, 3_000.0, 2_000.0, -np.inf])  # 20 MW: infeasible
    c = value_curve(q, v, H)
    assert c.power_mw.tolist() == [-100.0, 100.0]
    assert c.price_aud_per_mwh.tolist() == pytest.approx([70.0])


@pytest.mark.parametrize("seed", range(8))
def test_the_curve_is_the_argmax_at_every_price_and_monotone(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = np.arange(-300.0, 300.5, 0.5)
    concave = seed % 2 == 0  # V1 of a price-taker is concave; a price-maker's need not be
    s = -q * H
    v = (-0.02 * s**2 + rng.normal(0, 40) * s) if concave else rng.normal(0, 2_000, q.size)
    v = np.where(rng.random(q.size) < 0.05, -np.inf, v)  # some dispatches infeasible
    c = value_curve(q, v, H)
    assert np.all(np.diff(c.power_mw) > 0) and np.all(np.diff(c.price_aud_per_mwh) > 0)
    ok = np.isfinite(v)
    for p in rng.uniform(-1000, 2000, 400):
        got = c.at(p)
        f = p * q[ok] * H + v[ok]
        assert p * got * H + v[q == got][0] == pytest.approx(f.max(), rel=1e-12, abs=1e-9)
        assert got == _argmax(q[ok], v[ok], p)


def _cleared(bands, price: float) -> tuple[float, float]:
    """(dispatch, clearing price) of ``bands`` in a price-taker's market: 10 GW offered at
    ``price``, 1,500 MW of demand."""
    r = clear_bands(np.array([price]), np.array([10_000.0]), 1_500.0, bands=bands,
                    cap_aud_per_mwh=CAP, floor_aud_per_mwh=FLOOR, load_rule="demand_bid")
    return r.battery_dispatch_mw, r.price_aud_per_mwh


@pytest.mark.parametrize("seed", range(4))
def test_the_market_clears_the_curve_at_its_argmax(seed: int) -> None:
    """Offered as bands, the curve is dispatched, at each realised price, at the argmax."""
    rng = np.random.default_rng(100 + seed)
    q = np.arange(-300.0, 300.5, 10.0)  # (fewer steps than a curve may have: none merged)
    s = -q * H
    v = -0.05 * s**2 + rng.normal(60, 30) * s
    c = value_curve(q, v, H)
    bands = curve_bands(c, "2018-06-02", floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP)
    assert check_bands(bands, floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP,
                       max_discharge_mw=300.0, max_charge_mw=300.0,
                       load_rule="demand_bid") is None
    steps = set(bands.generation_price_aud_per_mwh) | set(bands.load_price_aud_per_mwh)
    for p in rng.uniform(-200, 400, 300):
        if any(abs(p - x) < 1e-6 for x in steps):
            continue  # (at a step's own price the market shares it pro rata)
        dispatch, price = _cleared(bands, float(p))
        assert price == pytest.approx(p)
        assert dispatch == pytest.approx(c.at(float(p)), abs=1e-9), p


def test_a_curve_of_many_steps_is_merged_to_the_limit_on_the_safe_side() -> None:
    q = np.linspace(0, 300, 601)
    v = -((q * H) ** 2) * 0.01 - q * H * np.linspace(0, 5, 601).cumsum() * 1e-3
    c = value_curve(q, v, H)
    assert c.power_mw.size > MAX_CURVE_STEPS + 1
    bands = curve_bands(c, "2018-06-02", floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP)
    assert len(bands.generation_price_aud_per_mwh) == MAX_CURVE_STEPS
    assert bands.max_generation_mw == pytest.approx(c.power_mw.max())
    for p in np.linspace(FLOOR + 1, 400, 200):  # merged: never sells more than the curve
        assert _cleared(bands, float(p))[0] <= c.at(float(p)) + 1e-9


def test_a_curve_keeps_every_rule_but_the_nems_ten_bands_and_trading_day() -> None:
    c = ValueCurve(np.array([-100.0, 0.0, 100.0]), np.array([40.0, 100.0]))
    b = curve_bands(c, "2018-06-02", floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP)
    assert (b.kind, b.load_price_aud_per_mwh, b.load_mw) == ("curve", (40.0,), (100.0,))
    assert (b.generation_price_aud_per_mwh, b.generation_mw) == ((100.0,), (100.0,))
    rules = dict(floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP, max_discharge_mw=300.0,
                 max_charge_mw=300.0, load_rule="demand_bid")
    assert check_bands(b, **rules) is None
    assert check_bands(msgspec.structs.replace(b, kind="nem"), **rules).kind == "band_count"
    crossing = msgspec.structs.replace(b, load_price_aud_per_mwh=(150.0,))
    assert check_bands(crossing, **rules).kind == "band_sides_cross"
    # A jump from buying to selling at one price: the sale stands a cent above it.
    jump = curve_bands(ValueCurve(np.array([-100.0, 100.0]), np.array([70.0])), "2018-06-02",
                       floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP)
    assert jump.load_price_aud_per_mwh == (70.0,)
    assert jump.generation_price_aud_per_mwh == (70.01,)
    assert check_bands(jump, **rules) is None


def test_the_shield_cuts_a_curve_to_what_the_battery_can_do_at_every_price() -> None:
    from bidder.shield import Shield

    battery = BatteryConfig(energy_capacity_mwh=1029.0, max_discharge_mw=300.0,
                            max_charge_mw=300.0)
    state = MarketState(market_id="m", interval_id=0, interval_end="2018-06-02T00:30:00",
                        interval_hours=H, step_of_day=0, steps_per_day=48,
                        price_forecast_aud_per_mwh=(50.0,), demand_forecast_mw=(1500.0,),
                        last_clearing_price_aud_per_mwh=None, price_cap_aud_per_mwh=CAP,
                        price_floor_aud_per_mwh=FLOOR)
    # 40 MWh stored: it can sell 80 MW for half an hour, not the curve's 300.
    tel = Telemetry(agent_id="battery", interval_id=-1, soe_mwh=40.0, soe_min_mwh=0.0,
                    soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0)
    c = ValueCurve(np.array([-300.0, -100.0, 0.0, 50.0, 300.0]),
                   np.array([20.0, 40.0, 100.0, 300.0]))
    bands = curve_bands(c, "2018-06-02", floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP)
    pair = Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=100.0, power_mw=50.0)
    d = Shield(battery, H).apply(msgspec.structs.replace(pair, bands=bands), pair, state, tel)
    assert d.source == "cut" and d.fired and d.proposed.soe_below_min_mwh > 0
    assert d.bid is not None and d.bid.bands is not None
    for p in np.linspace(-100, 1000, 300):  # the cut curve: min(q(p), 80 MW) everywhere
        if any(abs(p - x) < 1e-6 for x in c.price_aud_per_mwh):
            continue
        got = _cleared(d.bid.bands, float(p))[0]
        assert got == pytest.approx(min(c.at(float(p)), 80.0), abs=1e-6)


def _earned(cfg, controller: str = "mpc_dp_known") -> dict:
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    scenario = build_scenario(cfg)
    return run_simulation(scenario, controller_for(controller, scenario)).summary


def _with(cfg, *, battery_mw: float | None = None, **mpc):
    out = msgspec.structs.replace(cfg, mpc=msgspec.structs.replace(cfg.mpc, **mpc))
    if battery_mw is not None:
        out = msgspec.structs.replace(out, battery=msgspec.structs.replace(
            cfg.battery, max_discharge_mw=battery_mw, max_charge_mw=battery_mw,
            energy_capacity_mwh=battery_mw * 3.43))
    return out


def test_with_a_perfect_forecast_a_price_takers_curve_earns_what_the_pair_does(
        history_week) -> None:
    """A battery too small to move the price (5 MW): with the forecast perfect, the plan's
    first step is on the curve at the price it predicts, so the curve is the pair within
    the grid."""
    perfect = dict(forecast="no_battery_clearing_price", battery_mw=5.0)
    pair = _earned(_with(history_week, bids="pair", **perfect))
    curve = _earned(_with(history_week, bids="curve", curve="value", **perfect))
    assert curve["violations_after_shield"] == 0 and curve["cleared_share"] > 0.2
    assert curve["revenue_per_day_aud"] == pytest.approx(pair["revenue_per_day_aud"], rel=0.02)


def test_a_price_makers_supply_curve_passes_through_its_plan(history_week) -> None:
    """300 MW moves the price: the price-taker's curve sells where each price pays for the
    energy and so depresses the price it is paid; the supply curve passes through the
    plan's own point and keeps nearly all of the pair's revenue with a perfect forecast
    (measured on June 2018: 0.97 x the pair; the value curve 0.84 x)."""
    perfect = dict(forecast="no_battery_clearing_price")
    pair = _earned(_with(history_week, bids="pair", **perfect))["revenue_per_day_aud"]
    supply = _earned(_with(history_week, bids="curve", curve="supply", **perfect))
    value = _earned(_with(history_week, bids="curve", curve="value", **perfect))
    assert supply["violations_after_shield"] == 0
    assert supply["revenue_per_day_aud"] >= 0.93 * pair, (pair, supply["revenue_per_day_aud"])
    assert value["revenue_per_day_aud"] < supply["revenue_per_day_aud"]


@pytest.fixture
def history_week():
    from foundation.config import load_config
    from tests.conftest import REPO

    cfg = load_config(REPO / "configs" / "history.yaml")
    return msgspec.structs.replace(cfg, data=msgspec.structs.replace(
        cfg.data, start=datetime(2018, 6, 2), end=datetime(2018, 6, 9)))


def test_a_curve_needs_the_demand_bid_rule() -> None:
    from foundation.config import ConfigError, load_config
    from tests.conftest import REPO

    with pytest.raises(ConfigError, match="mpc.bids: curve needs"):
        load_config(REPO / "configs" / "paper.yaml",
                    mpc=msgspec.structs.replace(load_config(REPO / "configs" / "paper.yaml").mpc,
                                                bids="curve"))


def test_the_days_ladder_is_ten_increasing_prices_with_the_spike_levels() -> None:
    from bidder.curve import SPIKE_LEVELS_AUD_PER_MWH, day_ladder

    c = ValueCurve(np.array([-300.0, 0.0, 300.0]), np.array([35.0, 120.0]))
    forecast = np.array([20.0, 40.0, 60.0, 80.0, 90.0, 95.0, 70.0, 50.0])
    ladder = day_ladder(forecast, c, floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP)
    assert len(ladder) == 10 and all(b > a for a, b in zip(ladder, ladder[1:]))
    assert set(SPIKE_LEVELS_AUD_PER_MWH) <= set(ladder)
    assert FLOOR < ladder[0] and ladder[-1] < CAP
    # Too few distinct prices (a flat forecast, no step): still ten.
    flat = day_ladder(np.full(48, 50.0), ValueCurve(np.array([0.0]), np.array([])),
                      floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP)
    assert len(flat) == 10 and all(b > a for a, b in zip(flat, flat[1:]))


@pytest.mark.parametrize("seed", range(4))
def test_the_nem_bands_keep_the_rules_and_never_move_more_than_the_curve(seed: int) -> None:
    from bidder.curve import day_ladder, nem_bands
    from foundation.bands import BandBook

    rng = np.random.default_rng(200 + seed)
    q = np.arange(-300.0, 300.5, 10.0)
    s = -q * H
    c = value_curve(q, -0.05 * s**2 + rng.normal(60, 30) * s, H)
    ladder = day_ladder(rng.uniform(0, 200, 48), c, floor_aud_per_mwh=FLOOR,
                        cap_aud_per_mwh=CAP)
    book = BandBook()
    for soe in (100.0, 500.0):  # the day's first bid, then a rebid of availabilities
        bands = nem_bands(c, ladder, "2018-06-02", soe_mwh=soe)
        assert book.check(bands, "2018-06-02T12:00:00", floor_aud_per_mwh=FLOOR,
                          cap_aud_per_mwh=CAP, battery=BatteryConfig(
                              energy_capacity_mwh=1029.0, max_discharge_mw=300.0,
                              max_charge_mw=300.0), load_rule="demand_bid") is None
        book.count(bands)
    for p in rng.uniform(-200, 6000, 300):
        if any(abs(p - x) < 1e-6 for x in ladder):
            continue
        got = _cleared(bands, float(p))[0]
        want = c.at(float(p))
        # The same side as the curve, and never more of it.
        assert got * want >= 0 and abs(got) <= abs(want) + 1e-9, (p, got, want)


def test_a_purchase_limit_by_hand() -> None:
    """Buying 100 MW below $10, 50 MW to $200, idle to $500, selling 50 MW to $2,000, then
    100 MW; limited at $100 it buys 50 MW below $100 and nothing from there on; limited
    at $1,000 (above every purchase) it is the same curve; a curve that buys up to a
    sale's own step keeps that step."""
    from bidder.curve import limit_purchases

    c = ValueCurve(np.array([-100.0, -50.0, 0.0, 50.0, 100.0]),
                   np.array([10.0, 200.0, 500.0, 2_000.0]))
    got = limit_purchases(c, 100.0)
    np.testing.assert_array_equal(got.power_mw, [-100.0, -50.0, 0.0, 50.0, 100.0])
    np.testing.assert_array_equal(got.price_aud_per_mwh, [10.0, 100.0, 500.0, 2_000.0])
    assert (got.at(99.0), got.at(100.0), got.at(150.0), got.at(600.0)) == (-50.0, 0.0, 0.0,
                                                                           50.0)
    assert limit_purchases(c, 1_000.0) is c
    buys_on = ValueCurve(np.array([-300.0, 50.0]), np.array([3_000.0]))
    got = limit_purchases(buys_on, 1_420.0)
    np.testing.assert_array_equal(got.power_mw, [-300.0, 0.0, 50.0])
    np.testing.assert_array_equal(got.price_aud_per_mwh, [1_420.0, 3_000.0])
    at_the_step = ValueCurve(np.array([-300.0, 50.0]), np.array([1_420.0]))
    got = limit_purchases(at_the_step, 1_420.0)
    np.testing.assert_array_equal(got.power_mw, [-300.0, 50.0])
    np.testing.assert_array_equal(got.price_aud_per_mwh, [1_420.0])


@pytest.mark.parametrize("seed", range(3))
def test_a_limited_curve_never_buys_above_its_limit_and_keeps_every_rule(seed: int) -> None:
    """At every realised price the market dispatches the limited curve at the curve's
    argmax below the limit and at max(argmax, 0) from it on; its bands keep the rules."""
    from bidder.curve import limit_purchases

    rng = np.random.default_rng(300 + seed)
    q = np.arange(-300.0, 300.5, 10.0)
    s = -q * H
    v = -0.002 * s**2 + rng.normal(2_000, 300) * s  # energy worth about $2,000 a MWh
    c = value_curve(q, v, H)
    limit = 0.1 * CAP
    assert c.at(limit + 1.0) < 0  # (unlimited, it buys above the limit)
    bands = curve_bands(limit_purchases(c, limit), "2018-06-02", floor_aud_per_mwh=FLOOR,
                        cap_aud_per_mwh=CAP)
    assert check_bands(bands, floor_aud_per_mwh=FLOOR, cap_aud_per_mwh=CAP,
                       max_discharge_mw=300.0, max_charge_mw=300.0,
                       load_rule="demand_bid") is None
    assert max(p for p, mw in zip(bands.load_price_aud_per_mwh, bands.load_mw, strict=True)
               if mw > 0) <= limit  # (a band buys at or below its price)
    steps = set(bands.generation_price_aud_per_mwh) | set(bands.load_price_aud_per_mwh)
    for p in rng.uniform(0.0, 4_000.0, 300):
        if any(abs(p - x) < 1e-6 for x in steps):
            continue
        dispatch, price = _cleared(bands, float(p))
        want = c.at(float(p)) if p < limit else max(c.at(float(p)), 0.0)
        assert dispatch == pytest.approx(want, abs=1e-9), p


def test_a_purchase_limit_keeps_the_curve_out_of_buying_into_a_spike() -> None:
    """SA1, 2 to 10 July 2018 on the learned forecast (9 July: prices of $900 to $8,800
    from 10:00 to 16:00). The exact MPC's curve at its plan's value of stored energy buys
    up to the spike its forecast expects, as the marginal bid of a steep merit order (it
    pays its own bid); limited at a tenth of the cap it never buys above it, and earns
    more on that span."""
    from foundation.config import load_config
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation
    from tests.conftest import REPO

    got = {}
    for limit in (None, 0.1):
        cfg = load_config(REPO / "configs" / "history.yaml",
                          data={"start": datetime(2018, 7, 2), "end": datetime(2018, 7, 10)},
                          mpc={"bids": "curve", "curve_purchase_limit": limit})
        scenario = build_scenario(cfg)
        got[limit] = run_simulation(scenario, controller_for("mpc_dp_learned", scenario))
    free, limited = got[None], got[0.1]
    assert free.summary["risk"]["bought_above_tenth_cap_share"] > 0.0
    assert limited.summary["risk"]["bought_above_tenth_cap_share"] == 0.0
    caps = scenario.cap_aud_per_mwh[:scenario.n_intervals]  # (the cap in force)
    assert all(r.clearing_price_aud_per_mwh <= 0.1 * cap + 1e-6
               for r, cap in zip(limited.records, caps, strict=True) if r.dispatched_power_mw < 0)
    assert limited.summary["violations_after_shield"] == 0
    assert limited.summary["revenue_per_day_aud"] > free.summary["revenue_per_day_aud"]
