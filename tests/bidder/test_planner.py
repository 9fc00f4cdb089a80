"""The exact planner against brute force over every path on tiny markets, and hand-worked
cases where a concave model cannot find the optimum."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bidder.planner import DPPlanner
from bidder.response import KnownStack, LearnedStack
from foundation.config import BatteryConfig
from market_emulator.clearing import clear

CAP, FLOOR = 14_200.0, -1_000.0
PRICE = np.array([10.0, 30.0, 60.0, 95.0])
MW = np.array([100.0, 100.0, 100.0, 150.0])


def revenue(demand: float, power: float, hours: float) -> float:
    """The market's own clearing of a battery bid priced to clear (floor to sell, cap to buy)."""
    price = FLOOR if power > 0 else CAP
    r = clear(PRICE, MW, demand, bid_price_aud_per_mwh=price, bid_power_mw=power,
              cap_aud_per_mwh=CAP, floor_aud_per_mwh=FLOOR)
    return r.price_aud_per_mwh * r.battery_dispatch_mw * hours


def brute_force(planner: DPPlanner, soe: float, demand: np.ndarray, hours: float) -> float:
    """Every sequence of grid moves from ``soe``, valued by the market's own clearing."""
    b = planner.battery
    best = -np.inf
    for path in itertools.product(planner.powers, repeat=len(demand)):
        s, total = soe, 0.0
        for d, p in zip(demand, path, strict=True):
            s = float(planner.soe_after(s, np.array([p]))[0])
            if not b.soe_min_mwh - 1e-9 <= s <= b.energy_capacity_mwh + 1e-9:
                break
            total += revenue(d, p, hours)
        else:
            best = max(best, total)
    return best


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("efficiency", [1.0, 0.8])
def test_the_plan_is_the_best_of_every_path(seed: int, efficiency: float) -> None:
    rng = np.random.default_rng(seed)
    battery = BatteryConfig(energy_capacity_mwh=100.0, max_discharge_mw=50.0,
                            max_charge_mw=50.0, charge_efficiency=efficiency,
                            discharge_efficiency=efficiency)
    hours = 1.0
    planner = DPPlanner(battery, hours, hours, cells=4)
    demand = rng.uniform(60.0, 380.0, 4)
    soe = float(planner.grid[rng.integers(0, 5)])
    plan = planner.plan(soe, demand, np.full(4, CAP), np.full(4, FLOOR), KnownStack(PRICE, MW),
                        first_step="grid")
    assert plan.value_aud == pytest.approx(brute_force(planner, soe, demand, hours), abs=1e-6)


def test_it_sells_exactly_up_to_the_step_a_concave_model_smooths_over() -> None:
    """One interval, demand 260 MW: selling just under 60 MW keeps the $60 step (3,600 AUD);
    selling more drops the price to $30 (100 MW: 3,000). The best is non-concave in q."""
    battery = BatteryConfig(energy_capacity_mwh=500.0, max_discharge_mw=100.0,
                            max_charge_mw=100.0, initial_soe_mwh=500.0)
    planner = DPPlanner(battery, 1.0, 1.0)
    plan = planner.plan(500.0, np.array([260.0]), np.array([CAP]), np.array([FLOOR]),
                        KnownStack(PRICE, MW))
    assert plan.first_power_mw == pytest.approx(60.0, abs=1e-3) and plan.first_power_mw < 60.0
    assert plan.predicted_price_aud_per_mwh == 60.0
    assert revenue(260.0, plan.first_power_mw, 1.0) == pytest.approx(3600.0, abs=0.01)


def test_buy_low_sell_high_across_steps() -> None:
    """Two intervals, a night (50 MW) and a peak (330 MW): the first step is the best of a
    brute force over fine powers and every step edge, valued by the market's clearing."""
    battery = BatteryConfig(energy_capacity_mwh=100.0, max_discharge_mw=100.0,
                            max_charge_mw=100.0)
    planner = DPPlanner(battery, 1.0, 1.0, cells=200, first_step_mw=0.5)
    demand = np.array([50.0, 330.0])
    plan = planner.plan(0.0, demand, np.full(2, CAP), np.full(2, FLOOR), KnownStack(PRICE, MW))
    edges = np.array([100.0, 200.0, 300.0])
    buys = np.unique(np.concatenate([np.arange(0.0, 100.01, 0.5), edges - demand[0]]))
    sells = np.unique(np.concatenate([np.arange(0.0, 100.01, 0.5), demand[1] - edges - 1e-4]))
    best = max((revenue(demand[0], -b, 1.0) + revenue(demand[1], s, 1.0), b)
               for b in buys if 0 <= b <= 100 for s in sells if 0 <= s <= b)
    assert plan.value_aud == pytest.approx(best[0], abs=1e-6)
    assert plan.first_power_mw == pytest.approx(-best[1])


def test_planning_on_a_learned_stack_reaches_the_exact_knowledge_plan() -> None:
    rng = np.random.default_rng(2)
    known = KnownStack(PRICE, MW)
    learned = LearnedStack()
    for x in rng.uniform(1.0, 449.0, 4000):
        learned.observe(float(x), float(known.prices(np.array([x]), x + 1, CAP, FLOOR)[0]))
    battery = BatteryConfig(energy_capacity_mwh=200.0, max_discharge_mw=60.0,
                            max_charge_mw=60.0, initial_soe_mwh=100.0)
    planner = DPPlanner(battery, 0.5, 0.5, cells=80)
    for _ in range(10):
        demand = rng.uniform(80.0, 400.0, 12)
        soe = float(rng.uniform(0.0, 200.0))
        args = (soe, demand, np.full(12, CAP), np.full(12, FLOOR))
        exact = planner.plan(*args, known)
        mine = planner.plan(*args, learned)
        # The learned plan, valued by the true stack, is within a point spacing's MW of it.
        true_mine = revenue(demand[0], mine.first_power_mw, 0.5)
        true_exact = revenue(demand[0], exact.first_power_mw, 0.5)
        assert abs(mine.first_power_mw - exact.first_power_mw) < 1.0 or \
            true_mine == pytest.approx(true_exact, abs=60.0)
        assert mine.value_aud <= exact.value_aud + 1e-6  # caution never promises more


def test_idle_is_always_a_plan() -> None:
    battery = BatteryConfig(energy_capacity_mwh=100.0, max_discharge_mw=50.0, max_charge_mw=50.0)
    planner = DPPlanner(battery, 1.0, 1.0, cells=10)
    # Demand beyond the stack even without the battery: any purchase leaves it unserved.
    plan = planner.plan(0.0, np.array([500.0, 500.0]), np.full(2, CAP), np.full(2, FLOOR),
                        KnownStack(PRICE, MW))
    assert plan.first_power_mw == 0.0 and plan.value_aud == 0.0


def _taker_plan(soe: float, forecast: list[float], scenarios: list[list[float]] | None,
                persistence: float = 1.0, cells: int = 1):
    """A 100 MWh / 100 MW lossless battery, hourly, planning as a price-taker (a learned
    impact that has seen nothing: the price is the forecast, or the scenario)."""
    from bidder.response import LearnedImpact

    battery = BatteryConfig(energy_capacity_mwh=100.0, max_discharge_mw=100.0,
                            max_charge_mw=100.0, initial_soe_mwh=soe)
    planner = DPPlanner(battery, 1.0, 1.0, cells=cells)
    k = len(forecast)
    return planner.plan(soe, np.full(k, 1_000.0), np.full(k, CAP), np.full(k, FLOOR),
                        LearnedImpact(), price_forecast=np.array(forecast),
                        price_scenarios=None if scenarios is None else np.array(scenarios),
                        persistence=persistence)


def test_a_spike_in_one_scenario_of_ten_is_worth_a_tenth_of_it():
    """Full, this interval at $50, the next at $40 in nine scenarios and $1,000 in one.
    On the point forecast ($50, $40) it sells now (5,000 > 4,000). Over the scenarios
    the energy kept is worth 0.9 x 4,000 + 0.1 x 100,000 = 13,600 AUD: it holds."""
    point = _taker_plan(100.0, [50.0, 40.0], None)
    assert point.first_power_mw == 100.0 and point.value_aud == pytest.approx(5_000.0)
    paths = [[50.0, 40.0]] * 9 + [[50.0, 1_000.0]]
    plan = _taker_plan(100.0, [50.0, 40.0], paths)
    assert plan.first_power_mw == 0.0
    np.testing.assert_allclose(plan.value_next_aud, [0.0, 13_600.0])
    assert plan.value_aud == pytest.approx(13_600.0)


@pytest.mark.parametrize("seed", range(4))
def test_one_scenario_equal_to_the_forecast_is_the_point_plan(seed):
    """The same decision and price; the values to float32's precision (the recourse's)."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(-20.0, 300.0, 12)
    a = _taker_plan(40.0, list(f), None, cells=20)
    b = _taker_plan(40.0, list(f), [list(f)], cells=20)
    assert a.first_power_mw == b.first_power_mw
    assert a.predicted_price_aud_per_mwh == b.predicted_price_aud_per_mwh
    assert a.value_aud == pytest.approx(b.value_aud, rel=1e-6)
    np.testing.assert_allclose(a.value_next_aud, b.value_next_aud, rtol=1e-6)


@pytest.mark.parametrize("persistence, value", [(1.0, 10_000.0), (0.5, 8_750.0),
                                                (0.0, 7_500.0)])
def test_persistence_by_hand(persistence, value):
    """Full, $0 now; then scenario A $100, $0 and scenario B $0, $100. Two-stage
    (persistence 1): each recourse sells at its own $100, V1(full) = 10,000. Stagewise
    independent (0): after step 1 the energy is worth the mean, 5,000, whatever the path
    so far; A sells at step 1 (10,000), B holds (5,000): 7,500. Half way (0.5): B holds
    for 0.5 x 10,000 + 0.5 x 5,000 = 7,500, A sells (10,000): 8,750."""
    plan = _taker_plan(100.0, [0.0, 50.0, 50.0], [[0.0, 100.0, 0.0], [0.0, 0.0, 100.0]],
                       persistence)
    assert plan.value_next_aud[-1] == pytest.approx(value)


def test_scenarios_of_the_wrong_shape_are_refused():
    with pytest.raises(ValueError, match="price_scenarios"):
        _taker_plan(100.0, [0.0, 50.0, 50.0], [[0.0, 100.0]])


def _seen_impact(rng):
    """A learned impact that has seen itself move the price in several bands."""
    from bidder.response import LearnedImpact

    impact = LearnedImpact()
    for _ in range(400):
        q = float(rng.choice([-100.0, -50.0, -12.5, 0.0, 12.5, 50.0, 100.0]))
        f = float(rng.uniform(-60.0, 400.0))
        impact.observe(q, f - 0.1 * q + float(rng.normal(0.0, 3.0)), f)
    return impact


def test_a_learned_impact_gives_the_same_prices_row_by_row_as_element_by_element():
    """The planner's rewards ask one forecast per row (a column of them): answered a
    band's rows at a time, they are the prices asked element by element, bit for bit."""
    rng = np.random.default_rng(7)
    impact = _seen_impact(rng)
    powers = np.linspace(-100.0, 100.0, 33)
    d = rng.uniform(800.0, 1_500.0, 200)[:, None]
    f = rng.uniform(-80.0, 600.0, 200)[:, None]
    x = d - powers[None, :]
    by_row = impact.prices(x, d, CAP, FLOOR, f)
    by_element = impact.prices(x, d, CAP, FLOOR, np.broadcast_to(f, x.shape).copy())
    assert np.array_equal(by_row, by_element)
    assert len({int(b) for b in np.searchsorted(impact.band_edges_aud_per_mwh, f[:, 0])}) > 5


def test_the_scenario_recourse_is_the_move_by_move_backup_bit_for_bit():
    """The recourse takes every move at once through one strided view: the same float32
    sums and an exact max as a backup written move by move for each scenario."""
    rng = np.random.default_rng(11)
    battery = BatteryConfig(energy_capacity_mwh=100.0, max_discharge_mw=50.0,
                            max_charge_mw=50.0)
    planner = DPPlanner(battery, 1.0, 0.5, cells=40)
    impact = _seen_impact(rng)
    k, m = 10, 6
    demand = rng.uniform(900.0, 1_200.0, k)
    paths = rng.uniform(-50.0, 500.0, (m, k))
    cap, floor = np.full(k, CAP), np.full(k, FLOOR)
    plan = planner.plan(30.0, demand, cap, floor, impact, price_forecast=paths.mean(axis=0),
                        price_scenarios=paths)
    # By hand, scenario by scenario and move by move.
    n, off = planner.grid.size, planner.offsets
    values = []
    for w in range(m):
        r = planner.rewards(impact, demand[1:], cap[1:], floor[1:], planner.powers,
                            paths[w, 1:]).astype(np.float32)
        V = np.zeros(n, np.float32)
        for step in range(k - 2, -1, -1):
            new = np.full(n, -np.inf, np.float32)
            for a, o in enumerate(off):
                src = np.arange(n) + int(o)
                ok = (src >= 0) & (src < n)
                cand = np.full(n, -np.inf, np.float32)
                cand[ok] = V[src[ok]] + r[step, a]
                new = np.maximum(new, cand)
            V = new
        values.append(V)
    want = np.mean(np.array(values), axis=0, dtype=np.float64)
    assert np.array_equal(plan.value_next_aud, want)
    assert np.isfinite(plan.value_next_aud).all()
