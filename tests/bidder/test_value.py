"""The learner of the value of stored energy (``mpc_dp_value``): its fit against an
independent value iteration, its samples known at bid time only, its trust rule by hand,
and the market's shadow clearing of a curve from a shadow state."""

from __future__ import annotations

from datetime import datetime, timedelta

import msgspec
import numpy as np
import pytest

from bidder.value import ValueFunction
from foundation.battery import grid_moves
from foundation.config import BatteryConfig, load_config
from tests.conftest import REPO

PRICES = np.array([10.0, 50.0, 20.0, 80.0])
"""One day of four one-hour intervals, every day the same."""
BATTERY = BatteryConfig(energy_capacity_mwh=4.0, soe_min_mwh=0.0, max_discharge_mw=2.0,
                        max_charge_mw=2.0, charge_efficiency=1.0, discharge_efficiency=1.0,
                        initial_soe_mwh=0.0)


def periodic_value(grid, offsets, powers, gamma):
    """The exact discounted value of the post-decision state (after step tau) of the
    periodic market, by plain value iteration over (tau, state), no function fitted."""
    n, k = grid.size, PRICES.size
    V = np.zeros((k, n))
    for _ in range(2000):
        new = np.empty_like(V)
        for tau in range(k):
            nxt = (tau + 1) % k
            r = PRICES[nxt] * powers * 1.0
            for s in range(n):
                best = -np.inf
                for a, off in enumerate(offsets):
                    j = s + int(off)
                    if 0 <= j < n:
                        best = max(best, r[a] + gamma * V[nxt, j])
                new[tau, s] = best
        V = new
    return V


def periodic_samples(cells: int = 4, gamma: float = 0.9, days: int = 30):
    """Thirty days of the periodic market as samples, one feature per time of day, and
    its exact value: (cells, gamma, grid, offsets, exact, tau, x, x_next, rewards)."""
    grid = np.linspace(0.0, 4.0, cells + 1)
    offsets, powers = grid_moves(BATTERY, 1.0, 1.0)
    exact = periodic_value(grid, offsets, powers, gamma)
    k = PRICES.size
    tau = np.arange(days * k) % k
    x, x_next = np.eye(k)[tau], np.eye(k)[(tau + 1) % k]
    rewards = PRICES[(tau + 1) % k][:, None] * powers[None, :]
    return cells, gamma, grid, offsets, exact, tau, x, x_next, rewards


def test_the_fit_is_value_iteration_where_the_features_can_say_it() -> None:
    """With one feature per time of day and a piece per grid cell the fitted value can be
    any value on the grid, so fitted value iteration on thirty days of the periodic
    market's cleared prices must reach the exact value of each state of energy at each
    time of day (computed independently above), constants and all."""
    cells, gamma, grid, offsets, exact, tau, x, x_next, rewards = periodic_samples()
    k = PRICES.size
    vf = ValueFunction(grid, offsets, gamma=gamma, knots=cells, ridge=0.0)
    vf.fit(x, rewards, x_next, np.ones(tau.size, bool), sweeps=400)
    got = vf.values(np.eye(k))
    np.testing.assert_allclose(got, exact, rtol=1e-6, atol=1e-6)
    # The marginal value of energy is what the curve offers at: buy at 10 and 20, sell at
    # 50 and 80 (after the 10 $ hour the next is the 50 $ one, and so on).
    assert np.all(np.diff(got[3]) > 0)  # after the dear hour energy is bought cheap next


def test_a_correction_to_a_base_value_reaches_the_same_value() -> None:
    """``value.base: plan``: the fitted function corrects a given value per sample. From
    a base that is half the exact value (wrong in level and in shape) the base plus its
    correction reaches the exact value again; from the exact value the correction is
    nothing."""
    cells, gamma, grid, offsets, exact, tau, x, x_next, rewards = periodic_samples()
    k = PRICES.size
    for scale, want_zero in ((0.5, False), (1.0, True)):
        base, base_next = scale * exact[tau], scale * exact[(tau + 1) % k]
        vf = ValueFunction(grid, offsets, gamma=gamma, knots=cells, ridge=0.0)
        vf.fit(x, rewards, x_next, np.ones(tau.size, bool), sweeps=400, base=base,
               base_next=base_next)
        np.testing.assert_allclose(vf.values(x[:k], base[:k]), exact, rtol=1e-6, atol=1e-6)
        correction = np.abs(vf.values(np.eye(k))).max()
        assert (correction < 1e-6) if want_zero else (correction > 10.0)


def test_lambda_one_on_one_day_is_the_best_path_in_hindsight() -> None:
    """``lam = 1`` mixes in every later target: on a single day whose last sample's
    after-value is zero, the target of the first state is the best path through the
    day's cleared prices (a DP over the realised prices, by hand: buy 2 MWh at 10, sell at
    50, buy at 20, sell at 80 -> 2 x (40 + 60) = 200 from empty)."""
    grid = np.linspace(0.0, 4.0, 5)
    offsets, powers = grid_moves(BATTERY, 1.0, 1.0)
    prices = np.array([10.0, 50.0, 20.0, 80.0])
    x = np.ones((4, 1))
    rewards = prices[:, None] * powers[None, :]
    vf = ValueFunction(grid, offsets, gamma=1.0 - 1e-12, lam=1.0, knots=4)
    vf.theta = np.zeros((5, 1))  # fitted value nothing: only the chain counts
    y = vf.targets(x, rewards, x, np.array([True, True, True, False]))
    # Target of the state before the first price, from empty: the best path.
    assert y[0, 0] == pytest.approx(2 * (50 - 10) + 2 * (80 - 20), rel=1e-9)
    # Half full: buy 2 at 10, sell 2 at 50, keep 2 through the 20 $ hour, sell them at 80:
    # -20 + 100 + 160 (buying at 20 too would leave 2 MWh unsold: 2 MW a step).
    assert y[0, 2] == pytest.approx(240.0, rel=1e-9)
    # Full: sell 2 at 50 and 2 at 80 (energy left at the end is worth nothing here).
    assert y[0, 4] == pytest.approx(260.0, rel=1e-9)


def short_history(days: int = 4, **value):
    """SA1 from 2 June 2018, the learned forecast, curve bids, a learner quick to start."""
    return load_config(REPO / "configs" / "history.yaml",
                       data={"start": datetime(2018, 6, 2), "end": datetime(2018, 6, 2)
                             + timedelta(days=days)},
                       mpc={"bids": "curve"},
                       value={"warmup_days": 1, "trust_days": 2, "refit_every": 48,
                              "sweeps": 4, **value})


@pytest.mark.parametrize("base", ["none", "plan"])
def test_a_sample_joins_once_its_next_interval_has_cleared(base: str) -> None:
    """Each sample is the post-decision state of gate g (its features), the interval
    after it (g + 1, its cleared price) and the next gate's features; it joins at gate
    g + 2, the first gate that knows that price: never earlier (that would read a price
    not yet cleared), never paired with another gate's features. With ``value.base:
    plan`` it carries the plan values made at gates g and g + 1, and only those."""
    from bidder.agent import BidderCore
    from bidder.controller import Outcome
    from bidder.shield import Shield
    from bidder.value import gate_features
    from market_emulator.env import MarketEnv
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for

    cfg = short_history(days=2, base=base)
    scenario = build_scenario(cfg)
    ctl = controller_for("mpc_dp_value", scenario)
    env = MarketEnv(scenario, market_id="m", agent_id="battery")
    env.reset(seed=0)
    core = BidderCore(ctl, Shield(cfg.battery, scenario.energy_hours), "battery")
    features = {}
    plans = {}
    supervise = ctl.supervisor.supervise

    def recorded(state, telemetry):
        pair, plan = supervise(state, telemetry)
        plans[state.interval_id] = plan.value_next_aud.copy()
        return pair, plan

    ctl.supervisor.supervise = recorded
    joined = []
    for _ in range(scenario.n_intervals):
        state, tel = env.market_state(), env.telemetry()
        features[state.interval_id] = gate_features(state)
        before = len(ctl._samples)
        bid = core.act(state, tel)
        if len(ctl._samples) > before:
            joined.append((state.interval_id, ctl._samples[-1]))
        shadow = env.shadow(bid)
        out = env.step_bid(None if bid.abstain else bid)
        core.observe(Outcome(out.interval_id, out.revenue_aud,
                             out.clearing.battery_dispatch_mw, shadow))
    assert len(joined) == scenario.n_intervals - 2
    for t, (g, x, r, x_next, v1, v1_next) in joined:
        assert g == t - 2
        np.testing.assert_array_equal(x, features[g])
        np.testing.assert_array_equal(x_next, features[g + 1])
        if base == "plan":
            np.testing.assert_array_equal(v1, plans[g])
            np.testing.assert_array_equal(v1_next, plans[g + 1])
        else:
            assert v1 is None and v1_next is None
        idle = int(np.flatnonzero(ctl.supervisor.planner.powers == 0.0)[0])
        assert r[idle] == 0.0 and np.all(np.isfinite(r))
    assert ctl.value.fits >= 1 and ctl.days_judged >= 0


def test_the_trust_rule_by_hand() -> None:
    """A day's advantage: the learner's revenue (applied or in shadow) less the
    supervisor's, plus the difference of their end states valued at the day's median
    cleared price; authority while the mean advantage is above trust_z standard errors."""
    from bidder.registry import make_controller
    from gateway.messages import MarketState, Telemetry

    cfg = short_history()
    ctl = make_controller("mpc_dp_value", cfg)
    ctl._day, ctl._day_valued, ctl.authority = "2018-06-02", True, False
    ctl._day_revenue, ctl._shadow_soe = [1000.0, 400.0], 100.0
    ctl._day_prices = [10.0, 50.0, 30.0]
    state = MarketState(market_id="m", interval_id=48, interval_end="2018-06-03T04:30:00",
                        interval_hours=0.5, step_of_day=8, steps_per_day=48,
                        price_forecast_aud_per_mwh=(50.0,) * 48, demand_forecast_mw=(1e3,) * 48,
                        last_clearing_price_aud_per_mwh=30.0, price_cap_aud_per_mwh=14200.0,
                        price_floor_aud_per_mwh=-1000.0)

    def tel(soe: float) -> Telemetry:
        return Telemetry(agent_id="battery", interval_id=47, soe_mwh=soe, soe_min_mwh=0.0,
                         soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0)

    ctl._new_day(state, tel(300.0))
    # The learner was in shadow: its state 100 MWh, the supervisor's (the plant's) 300.
    assert list(ctl._advantages) == [pytest.approx(1000 - 400 + (100 - 300) * 30)]
    assert ctl.authority is False and ctl._shadow_soe == 300.0 and ctl._day == "2018-06-03"
    ctl._advantages.clear()
    ctl._advantages.extend([1000.0, 1200.0])  # mean 1100, standard error 100
    assert ctl._beats_supervisor()
    ctl.config = msgspec.structs.replace(ctl.config, trust_z=11.5)
    assert not ctl._beats_supervisor()


def test_the_market_clears_a_shadow_curve_from_the_shadow_state() -> None:
    """A curve that sells 300 MW, from a shadow state of 1,029 MWh while the plant is
    empty: the market clears it from the shadow state (the plant could not), and gives
    nothing for a shadow state outside the battery's limits."""
    from bidder.curve import ValueCurve, curve_bands
    from gateway.messages import Bid, BidInfo
    from market_emulator.env import MarketEnv
    from market_emulator.scenario import build_scenario

    cfg = short_history(days=1)
    env = MarketEnv(build_scenario(cfg), market_id="m", agent_id="battery")
    env.reset(seed=0)
    assert env.plant.soe_mwh == 0.0
    bands = curve_bands(ValueCurve(np.array([0.0, 300.0]), np.array([-1000.0])), "2018-06-01",
                        floor_aud_per_mwh=-1000.0, cap_aud_per_mwh=14200.0)

    def with_shadow(soe):
        return Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=0.0, power_mw=0.0,
                   info=BidInfo(shadow_power_mw=300.0, shadow_price_aud_per_mwh=-1000.0,
                                shadow_bands=bands, shadow_soe_mwh=soe))

    assert env.shadow(with_shadow(None)) == (0.0, 0.0)  # from the empty plant: refused
    mw, aud = env.shadow(with_shadow(1029.0))
    assert mw == pytest.approx(300.0) and aud != 0.0
    assert env.shadow(with_shadow(2000.0)) == (0.0, 0.0)
    assert env.plant.soe_mwh == 0.0  # the plant untouched


def test_the_feed_settles_a_shadow_curve_by_a_bids_own_rules() -> None:
    """The feed's shadow settlement of a curve from a shadow state: a whole curve is
    settled from that state; a forged one (its prices not increasing) settles nothing."""
    from bidder.curve import ValueCurve, curve_bands
    from gateway.messages import Bid, BidInfo, MarketState, Telemetry
    from market_emulator.feed import FeedInterval
    from market_emulator.shadow import ShadowMarket

    cfg = short_history()
    market = ShadowMarket(cfg, market_id="m", agent_id="battery", epoch="e")
    end = datetime(2018, 6, 2, 0, 30)
    good = curve_bands(ValueCurve(np.array([0.0, 300.0]), np.array([-1000.0])), "2018-06-01",
                       floor_aud_per_mwh=-1000.0, cap_aud_per_mwh=14200.0)
    forged = msgspec.structs.replace(good, generation_price_aud_per_mwh=(50.0, 40.0),
                                     generation_mw=(100.0, 100.0))
    st = MarketState(market_id="m", interval_id=1, interval_end=end.isoformat(),
                     interval_hours=0.5, step_of_day=0, steps_per_day=48,
                     price_forecast_aud_per_mwh=(60.0,), demand_forecast_mw=(1000.0,),
                     last_clearing_price_aud_per_mwh=60.0, price_cap_aud_per_mwh=14200.0,
                     price_floor_aud_per_mwh=-1000.0)
    tel = Telemetry(agent_id="battery", interval_id=0, soe_mwh=0.0, soe_min_mwh=0.0,
                    soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0)
    it = FeedInterval(end, "SA1", 60.0, 1000.0, 30, "test")

    def shadow_of(bands):
        bid = Bid(agent_id="battery", interval_id=1, price_aud_per_mwh=0.0, power_mw=0.0,
                  info=BidInfo(shadow_power_mw=300.0, shadow_price_aud_per_mwh=-1000.0,
                               shadow_bands=bands, shadow_soe_mwh=1029.0))
        return market.settle(st, tel, bid, it, 1).other

    assert shadow_of(good).dispatched_power_mw == pytest.approx(300.0)
    assert shadow_of(forged).dispatched_power_mw == 0.0


def test_the_td_lambda_targets_are_the_one_row_backups_chained_bit_for_bit() -> None:
    """The recursion's fast path (one preallocated window, written into) gives exactly
    the targets of its definition: newest first, y_i = backup(r_i, (1 - λ) V(x'_i) +
    λ y_{i+1}) where sample i + 1 follows i, else backup(r_i, V(x'_i))."""
    grid = np.linspace(0.0, 40.0, 41)
    offsets = np.arange(-6, 7)
    rng = np.random.default_rng(3)
    n = 60
    x, x_next = rng.normal(size=(n, 4)), rng.normal(size=(n, 4))
    rewards = rng.normal(size=(n, offsets.size)) * 30.0
    chained = rng.random(n) > 0.2
    chained[-1] = False
    v = ValueFunction(grid, offsets, gamma=0.99, lam=0.7, knots=4)
    v.theta = rng.normal(size=(v.basis.shape[1], 4))
    v_next = v.values(x_next)
    want = np.empty_like(v_next)
    for i in range(n - 1, -1, -1):
        after = (v_next[i] if not chained[i]
                 else (1 - v.lam) * v_next[i] + v.lam * want[i + 1])
        want[i] = v.backup(rewards[i:i + 1], after[None, :])[0]
    got = v.targets(x, rewards, x_next, chained)
    assert np.array_equal(got, want)
    assert np.isfinite(got).all()


def test_a_plan_based_value_as_the_plans_own_terminal_is_refused() -> None:
    from foundation.config import ConfigError

    with pytest.raises(ConfigError, match="value.terminal with value.base: plan"):
        load_config(REPO / "configs" / "history.yaml", value={"terminal": True, "base": "plan"})
