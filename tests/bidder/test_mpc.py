"""The price-taker MPC with each of its solvers (proxsuite dense, PIQP banded):
hand-computed optima, the relaxed-first shortcut against solving both mode QPs, and the
exact MILP (HiGHS) on real 2018 prices with efficiency 0.9 and negative prices."""

from __future__ import annotations

from datetime import datetime

import msgspec
import numpy as np
import pytest

from bidder.mpc import MPCError, PriceTakerMPC
from foundation.battery import soe_after
from foundation.config import BatteryConfig, MPCConfig
from market_emulator.dataset import load_dataset
from tests.reference.milp_mpc import solve_milp

SOLVERS = ["proxsuite", "piqp"]
REL_GAP = 1e-3  # the bound: within 0.1 % of the MILP
ABS_GAP_AUD = 1.0  # floor for windows whose optimum is ~0 AUD (relative gap undefined)


def small(eta: float = 1.0, soe0: float = 0.0) -> BatteryConfig:
    return BatteryConfig(energy_capacity_mwh=100, max_discharge_mw=100, max_charge_mw=100,
                         charge_efficiency=eta, discharge_efficiency=eta, initial_soe_mwh=soe0)


@pytest.mark.parametrize(("prices", "eta", "soe0", "objective", "first"), [
    ([10.0, 50.0], 1.0, 0.0, 4000.0, -100.0),            # charge low, sell high
    ([50.0, 10.0, 50.0], 1.0, 100.0, 9000.0, 100.0),     # sell, refill, sell
    ([10.0, 50.0], 0.9, 0.0, -1000.0 + 81.0 * 50.0, -100.0),  # 100 MWh in, 90 stored, 81 out
    ([30.0, 30.0, 30.0], 1.0, 0.0, 0.0, 0.0),            # flat prices, empty: nothing to gain
    ([40.0, 20.0], 1.0, 100.0, 4000.0, 100.0),           # full: sell now, cheap later is worse
])
@pytest.mark.parametrize("solver", SOLVERS)
def test_hand_computed_optima(prices, eta, soe0, objective, first, solver):
    mpc = PriceTakerMPC(small(eta, soe0), 1.0, MPCConfig(solver=solver))
    plan = mpc.plan(np.array(prices), soe0)
    # Where every plan earns the same (flat prices) only the small regularization picks
    # the idle one; PIQP's interior point stops within 0.1 % of max power of it
    # (bidder.mpc._PIQP_EPS), and its revenue within 1e-5 of a full battery's worth at
    # the highest price; proxsuite's active set lands on it.
    exact = solver == "proxsuite"
    worth = 100.0 * max(prices)
    assert plan.objective_aud == pytest.approx(objective, rel=1e-4,
                                               abs=1e-2 if exact else 1e-5 * worth)
    assert plan.first_power_mw == pytest.approx(first, abs=1e-3 if exact else 0.1)
    milp = solve_milp(small(eta, soe0), 1.0, np.array(prices), soe0)
    assert milp.objective_aud == pytest.approx(objective, rel=1e-6, abs=1e-6)


def test_bad_inputs_raise():
    mpc = PriceTakerMPC(small(), 1.0, MPCConfig())
    with pytest.raises(MPCError, match="finite"):
        mpc.plan(np.array([1.0, np.nan]), 0.0)
    with pytest.raises(MPCError, match="outside"):
        mpc.plan(np.array([1.0, 2.0]), 150.0)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("eta", [1.0, 0.9])
def test_relaxed_first_equals_solving_both_modes(eta, solver):
    rng = np.random.default_rng(7)
    b = BatteryConfig(energy_capacity_mwh=1029, max_discharge_mw=300, max_charge_mw=300,
                      charge_efficiency=eta, discharge_efficiency=eta)
    fast = PriceTakerMPC(b, 0.5, MPCConfig(solver=solver))
    both = PriceTakerMPC(b, 0.5, MPCConfig(solver=solver), modes="both")
    for _ in range(60):
        prices = rng.choice([-40.0, -5.0, 0.0, 20.0, 45.0, 80.0, 150.0], size=48)
        soe = float(rng.uniform(0, 1029))
        a, c = fast.plan(prices, soe), both.plan(prices, soe)
        assert c.qp_solves == 2
        assert a.objective_aud == pytest.approx(c.objective_aud, rel=2e-4, abs=ABS_GAP_AUD)


def rolling_qp_vs_milp(prices: np.ndarray, battery: BatteryConfig, hours: float, horizon: int,
                       solver: str = "proxsuite"):
    mpc = PriceTakerMPC(battery, hours, MPCConfig(horizon=horizon, solver=solver))
    soe, worst, mixed = battery.initial_soe_mwh, 0.0, 0
    for t in range(len(prices) - horizon):
        window = prices[t:t + horizon]
        plan = mpc.plan(window, soe)
        milp = solve_milp(battery, hours, window, soe)
        gap = abs(plan.objective_aud - milp.objective_aud)
        assert gap <= max(REL_GAP * abs(milp.objective_aud), ABS_GAP_AUD), (t, plan, milp)
        worst = max(worst, gap / max(abs(milp.objective_aud), 1.0))
        # the applied (first) interval never both charges and discharges
        assert plan.discharge_mw[0] * plan.charge_mw[0] == 0.0
        mixed += int(np.any((plan.discharge_mw > 0) & (plan.charge_mw > 0)))
        soe = min(max(soe_after(battery, soe, plan.first_power_mw, hours),
                      battery.soe_min_mwh), battery.energy_capacity_mwh)
    return worst, mixed


@pytest.mark.parametrize(("solver", "resolution", "horizon", "windows"), [
    ("proxsuite", 30, 48, 300), ("proxsuite", 5, 48, 300),
    ("piqp", 30, 48, 300), ("piqp", 5, 288, 60),  # the five-minute configs' 24 h horizon
])
def test_qp_within_0_1_percent_of_milp_on_real_prices_eta_0_9(solver, resolution, horizon,
                                                              windows):
    series = load_dataset().series("SA1", resolution)
    rrp = series.rrp_aud_per_mwh
    # Start before the first stretch of negative prices so the windows cover them.
    first_negative = int(np.flatnonzero(rrp < 0)[0])
    start = max(0, first_negative - windows // 3)
    prices = rrp[start:start + windows + horizon]
    assert np.count_nonzero(prices < 0) >= 2
    battery = BatteryConfig(energy_capacity_mwh=1029, max_discharge_mw=300, max_charge_mw=300,
                            charge_efficiency=0.9, discharge_efficiency=0.9)
    worst, _ = rolling_qp_vs_milp(prices, battery, resolution / 60.0, horizon, solver)
    assert worst <= REL_GAP


def _two_fresh_runs(cfg) -> tuple[list, list]:
    """The MPC run twice on ``cfg``, with fresh controllers and a different heap between."""
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    scenario = build_scenario(cfg)
    first = run_simulation(scenario, controller_for("mpc", scenario, record=True)).records
    clutter = [np.random.default_rng(i).random(97 + i) for i in range(300)]  # move the heap
    second = run_simulation(scenario, controller_for("mpc", scenario)).records
    del clutter
    return first, second


def _until(cfg, end: datetime):
    return msgspec.structs.replace(cfg, data=msgspec.structs.replace(cfg.data, end=end))


def test_plans_depend_on_their_inputs_alone(paper_config):
    """Two fresh controllers in one process, with different heap histories in between,
    make bit-identical plans over a week of the paper run (with proxsuite's vectorised
    builds they drift apart within a few dozen intervals: bidder/_proxsuite.py)."""
    from bidder._proxsuite import BUILD

    assert BUILD == "proxsuite_pywrap"
    first, second = _two_fresh_runs(_until(paper_config, datetime(2018, 6, 9)))
    assert first == second


def test_banded_plans_depend_on_their_inputs_alone():
    """PIQP's portable build (bidder/_piqp.py): two fresh controllers with different heap
    histories make bit-identical plans over a day of the five-minute scenario (H = 288)."""
    from bidder._piqp import BUILD
    from foundation.config import load_config
    from tests.conftest import REPO

    assert BUILD == "piqp_python"
    cfg = load_config(REPO / "configs" / "paper-5min.yaml")
    assert cfg.mpc.solver == "piqp" and cfg.mpc.horizon == 288
    first, second = _two_fresh_runs(_until(cfg, datetime(2018, 6, 3, 12)))
    assert first == second
    assert any(r.dispatched_power_mw != 0 for r in first)  # the plans did something
