"""The residual learner's trust rule: on a market where its corrections are worse it never
acts (the bids are its supervisor's, exactly); where they are better it takes over and
earns more; the advantage is the formula's."""

from __future__ import annotations

from datetime import datetime

import msgspec
import numpy as np
import pytest
import torch

from bidder.registry import make_controller
from market_emulator.scenario import build_scenario
from pricemaker.simulate import run_simulation


class FixedPolicy:
    """A policy that always proposes the same correction (in [-1, 1]^2)."""

    def __init__(self, correction: tuple[float, float]):
        self.correction = torch.tensor(correction, dtype=torch.float32)
        self.version = 10_000  # past any warm-up
        self.has_weights = True

    def actor_mean(self, observation: torch.Tensor) -> torch.Tensor:
        return self.correction


def _config(paper_config, *, offers=None, **mpc):
    market = paper_config.market if offers is None else msgspec.structs.replace(
        paper_config.market, offers=offers)
    cfg = msgspec.structs.replace(
        paper_config, data=msgspec.structs.replace(paper_config.data, end=datetime(2018, 6, 9)),
        mpc=msgspec.structs.replace(paper_config.mpc, **mpc), market=market,
        residual=msgspec.structs.replace(paper_config.residual, trust_window=48, trust_min=48,
                                         exploration_sigma=0.0))
    return msgspec.convert(msgspec.to_builtins(cfg, builtin_types=(datetime,)), type(cfg))


def _run(cfg, name: str, policy=None):
    scenario = build_scenario(cfg)
    extra = {} if policy is None else {"policy": policy, "sink": lambda m: None}
    ctrl = make_controller(name, cfg, **extra)
    return ctrl, run_simulation(scenario, ctrl)


def test_a_worse_learner_never_acts_and_the_bids_are_the_supervisors(paper_config) -> None:
    cfg = _config(paper_config)
    _, sup = _run(cfg, "mpc_dp_learned")
    # Always sell 10 % of the power more, a dollar above the supervisor's price.
    ctrl, res = _run(cfg, "residual_ac", FixedPolicy((1.0, 0.2)))
    assert ctrl.evaluations > 100 and ctrl.authority is False
    assert all(r.k == 0.0 for r in res.records)
    fields = ("bid_price_aud_per_mwh", "bid_power_mw", "dispatched_power_mw", "soe_mwh",
              "revenue_aud", "clearing_price_aud_per_mwh")
    for a, b in zip(res.records, sup.records, strict=True):
        for f in fields:
            x, y = getattr(a, f), getattr(b, f)
            assert x == y or (np.isnan(x) and np.isnan(y)), f
    assert res.summary["revenue_aud"] == sup.summary["revenue_aud"]
    # Its proposals were judged, in shadow, and found wanting.
    assert sum(ctrl.window) < 0


def test_a_better_learner_takes_over_and_earns_more(paper_config) -> None:
    """A supervisor whose model of the stack is $3 too high offers above the true marginal
    price: it is often the marginal offer, partly dispatched. A learner that always bids
    $3.50 lower clears in full: it wins those intervals, takes the authority, and earns
    more than its supervisor."""
    from bidder.dp_mpc import DPMPCController
    from bidder.residual import ResidualController
    from bidder.response import KnownStack

    cfg = _config(paper_config)
    scenario = build_scenario(cfg)
    price, mw = scenario.offer_price_aud_per_mwh, scenario.offer_mw

    def supervisor() -> DPMPCController:
        return DPMPCController(cfg.battery, cfg.energy_hours, cfg.interval_hours,
                               KnownStack(price + 3.0, mw))

    sup = run_simulation(scenario, supervisor())
    ctrl = ResidualController(cfg.battery, cfg.energy_hours, cfg.residual, supervisor(),
                              policy=FixedPolicy((0.0, -3.5 / 5.0)), sink=lambda m: None)
    res = run_simulation(scenario, ctrl)
    assert sup.summary["cleared_share"] < 0.95  # the model's error costs the supervisor
    authority = np.array([r.k for r in res.records])
    # It needs 48 evaluations (every other interval) before it may act; then it keeps it.
    assert authority[:96].sum() == 0 and authority[150:].mean() > 0.5
    assert res.summary["revenue_aud"] > sup.summary["revenue_aud"] * 1.01
    assert res.summary["violations_after_shield"] == 0


def test_the_advantage_is_revenue_plus_the_value_of_the_energy(paper_config) -> None:
    from bidder.controller import Outcome
    from bidder.planner import DPPlan
    from bidder.residual import _Pending
    from bidder.shield import SAFE, ShieldDecision
    from gateway.messages import Bid

    cfg = _config(paper_config)
    ctrl = make_controller("residual_ac", cfg, policy=FixedPolicy((0.0, 0.0)),
                           sink=lambda m: got.append(m))
    got: list = []
    grid = np.array([0.0, 500.0, 1029.0])
    plan = DPPlan(first_power_mw=100.0, predicted_price_aud_per_mwh=50.0,
                  predicted_revenue_aud=2500.0, value_aud=0.0, grid_mwh=grid,
                  value_next_aud=np.array([0.0, 25_000.0, 40_000.0]))
    bid = Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=49.0, power_mw=100.0)
    ctrl._pending = _Pending(0, "e", np.zeros(9), np.zeros(2), bid, bid, False, True, 500.0,
                             plan, 10_000, (1500.0, 14_200.0, -1000.0, 60.0))
    # Applied (the supervisor's): 100 MW for 2,500 AUD; in shadow (the proposal): 80 MW for
    # 2,200 AUD, 10 MWh more left, worth 25,000 / 500 = 50 AUD/MWh by the plan's value.
    ctrl.observe(Outcome(0, 2500.0, 100.0, shadow=(80.0, 2200.0)),
                 ShieldDecision(bid, "proposed", SAFE, SAFE))
    assert got and got[0].reward == pytest.approx((2200.0 - 2500.0 + 10.0 * 50.0) * 1e-3)
    assert ctrl.window[-1] == pytest.approx(200.0)
    # A market that clears no shadow bid: the supervisor's model estimates the other one.
    from bidder.response import KnownStack

    ctrl.supervisor.response = KnownStack(np.array([30.0, 60.0]), np.array([1400.0, 1000.0]))
    proposal = Bid(agent_id="battery", interval_id=1, price_aud_per_mwh=55.0, power_mw=80.0)
    ctrl._pending = _Pending(1, "e", np.zeros(9), np.zeros(2), bid, proposal, False, True,
                             500.0, plan, 10_000, (1500.0, 14_200.0, -1000.0, 60.0))
    ctrl.observe(Outcome(1, 2500.0, 100.0), ShieldDecision(bid, "proposed", SAFE, SAFE))
    # 80 MW at $60 (1,420 MW left to the others: the $60 step) for half an hour: 2,400 AUD.
    assert got[-1].reward == pytest.approx((2400.0 - 2500.0 + 10.0 * 50.0) * 1e-3)
