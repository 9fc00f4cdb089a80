"""The learned bidder: the blend, the risk schedule, the penalty, and a short run."""

from __future__ import annotations

import math
from datetime import datetime

import msgspec
import numpy as np
import pytest

from bidder.learned import RiskSchedule, exploration_noise, penalty_aud
from bidder.shield import Violations
from foundation.config import SupervisedACConfig


def test_paper_risk_schedule() -> None:
    r = RiskSchedule(SupervisedACConfig())
    assert [r.at(t) for t in (0, 399, 400, 409, 410, 419, 420)] == \
        [0.0, 0.0, 0.0, 0.0, 0.005, 0.005, 0.01]
    assert r.at(400 + 10 * 100) == pytest.approx(0.5)
    assert r.at(100_000) == 0.5


def test_adaptive_schedule_rises_only_while_the_learner_wins() -> None:
    r = RiskSchedule(SupervisedACConfig(k_schedule="adaptive", k_hold_intervals=0, k_every=2))
    for _ in range(2):
        r.record(learner_aud=10.0, supervisor_aud=5.0)
    assert r.at(2) == 0.005
    for _ in range(2):
        r.record(learner_aud=1.0, supervisor_aud=5.0)
    assert r.at(4) == 0.005  # lost: no step


def test_penalty_weights_each_violation() -> None:
    cfg = SupervisedACConfig(penalty_aud_per_mw=2.0, penalty_aud_per_mwh=3.0,
                             penalty_aud_per_aud_per_mwh=5.0, penalty_non_finite_aud=99.0)
    assert penalty_aud(Violations(), cfg) == 0.0
    assert penalty_aud(Violations(power_excess_mw=10.0, soe_below_min_mwh=1.0,
                                  soe_above_max_mwh=0.5, price_excess_aud_per_mwh=4.0),
                       cfg) == 20.0 + 4.5 + 20.0
    assert penalty_aud(Violations(non_finite=True), cfg) == 99.0


@pytest.fixture(scope="module")
def short_run(paper_config):
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    cfg = msgspec.structs.replace(
        paper_config, data=msgspec.structs.replace(paper_config.data, end=datetime(2018, 6, 14)),
        supervised_ac=msgspec.structs.replace(paper_config.supervised_ac, k_hold_intervals=100))
    scenario = build_scenario(cfg)
    controller = controller_for("supervised_ac", scenario)
    mpc = run_simulation(scenario, controller_for("mpc", scenario))
    return run_simulation(scenario, controller), controller, mpc


def test_the_exploration_noise_is_torchs_own_draw_bit_for_bit() -> None:
    """The bidder draws its exploration without torch; the draws must stay torch's, which
    every published learner figure was made with: the seeds of the paper's intervals and
    seeds, random ones, and seeds past 32 bits (torch keeps their low 32 bits)."""
    import random

    import torch

    rng = random.Random(7)
    seeds = [s * 1_000_003 + t + 1 for s in range(4) for t in range(0, 6000, 7)]
    seeds += [rng.getrandbits(64) >> 1 for _ in range(3000)] + [0, 2**32 - 1, 2**32, 2**63 - 1]
    for seed in seeds:
        g = torch.Generator().manual_seed(seed)
        want = torch.randn(2, generator=g, dtype=torch.float64).numpy()
        np.testing.assert_array_equal(exploration_noise(seed), want, err_msg=str(seed))


def test_k_zero_bids_exactly_the_supervisor(short_run) -> None:
    result, _, mpc = short_run
    # Until k rises, the learned bidder is the MPC, bit for bit.
    for r, m in zip(result.records[:100], mpc.records[:100], strict=True):
        assert r.k == 0.0 and r.bid_power_mw == m.bid_power_mw
        assert r.bid_price_aud_per_mwh == m.bid_price_aud_per_mwh
        assert r.soe_mwh == m.soe_mwh


def test_learned_run_is_safe_and_learns(short_run) -> None:
    result, controller, _ = short_run
    recs = result.records
    n = len(recs)
    assert result.summary["violations_after_shield"] == 0
    assert [r.policy_version for r in recs] == list(range(n))
    assert controller.learner.version == n - 1  # the last transition has no next state
    assert max(r.k for r in recs) > 0.0
    blended = [r for r in recs if r.k > 0]
    assert any(r.bid_power_mw != r.supervisor_bid_power_mw for r in blended)
    assert all(math.isfinite(r.actor_bid_power_mw) for r in recs)
    # The shield caught the unsafe blends: each such interval bid the supervisor (or nothing).
    for r in recs:
        if r.shield_fired:
            assert r.bid_power_mw in (0.0, r.supervisor_bid_power_mw)
    stats = controller.updates
    assert len(stats) == n - 1 and all(np.isfinite(s["critic_loss"]) for s in stats)
    assert result.summary["learner"]["updates"] == n - 1


def test_csv_has_the_learner_columns(short_run, tmp_path) -> None:
    from foundation.records import (
        INTERVAL_COLUMNS,
        LEARNER_COLUMNS,
        write_intervals_csv,
    )

    result, _, mpc = short_run
    write_intervals_csv(tmp_path / "a.csv", result.records)
    write_intervals_csv(tmp_path / "m.csv", mpc.records)
    assert (tmp_path / "a.csv").read_text().splitlines()[0].split(",") == \
        list(INTERVAL_COLUMNS + LEARNER_COLUMNS)
    assert (tmp_path / "m.csv").read_text().splitlines()[0].split(",") == list(INTERVAL_COLUMNS)


def test_the_adaptive_rule_is_told_its_supervisors_bid_cleared_in_shadow(paper_config) -> None:
    """Under ``k_schedule: adaptive`` the learner asks the market to clear its supervisor's
    bid in shadow, and compares with what that earned: while k = 0 it bids the supervisor's
    bid, so the two revenues are the same, interval for interval (0 AUD if no shadow came)."""
    from market_emulator.env import MarketEnv
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    cfg = msgspec.structs.replace(
        paper_config, data=msgspec.structs.replace(paper_config.data, end=datetime(2018, 6, 3)),
        supervised_ac=msgspec.structs.replace(paper_config.supervised_ac, k_schedule="adaptive"))
    scenario = build_scenario(cfg)
    controller = controller_for("supervised_ac", scenario)
    result = run_simulation(scenario, controller)
    learner, supervisor = controller.risk._learner_aud, controller.risk._supervisor_aud
    assert len(supervisor) == len(result.records) == 49
    assert supervisor == learner and sum(abs(x) for x in supervisor) > 0
    # And the shadow is the market's own clearing of the supervisor's bid alone.
    env = MarketEnv(scenario)
    env.reset(seed=0)
    first = result.records[0]
    from gateway.messages import Bid

    bid = Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=first.bid_price_aud_per_mwh,
              power_mw=first.supervisor_bid_power_mw)
    assert env.preview(bid)[1] == supervisor[0]
