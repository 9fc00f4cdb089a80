"""The gymnasium environment passes gymnasium's and torchrl's checkers, and behaves as a
market: revenue = price x dispatched MW x hours, infeasible bids rejected, not crashing."""

from __future__ import annotations

from datetime import datetime

import msgspec
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from gateway.messages import Bid
from market_emulator.env import MarketEnv
from market_emulator.scenario import build_scenario


@pytest.fixture(scope="module")
def short_scenario(paper_config):
    data = msgspec.structs.replace(paper_config.data, end=datetime(2018, 6, 4, 0, 0))
    return build_scenario(msgspec.structs.replace(paper_config, data=data))


# The action is a bid in physical units ($/MWh, MW) by design; normalising it is the
# policy's job (trainer issue), so gymnasium's advice to normalise is not taken here.
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_gymnasium_check_env(short_scenario):
    check_env(MarketEnv(short_scenario), skip_render_check=True)


def test_torchrl_check_env_specs(short_scenario):
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    env = GymWrapper(MarketEnv(short_scenario))
    check_env_specs(env, seed=0)
    rollout = env.rollout(10)
    assert rollout["next", "reward"].shape == (10, 1)


def test_episode_spans_the_scenario_and_revenue_is_price_x_mw_x_hours(short_scenario):
    env = MarketEnv(short_scenario)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (5,)
    assert short_scenario.n_intervals == 2 * 48 + 1
    steps, done = 0, False
    while not done:
        action = np.array([50.0, -100.0 if steps % 2 == 0 else 100.0], np.float32)
        obs, reward, done, truncated, info = env.step(action)
        assert reward == pytest.approx(info["clearing_price_aud_per_mwh"]
                                       * info["dispatched_power_mw"] * 0.5)
        steps += 1
    assert steps == short_scenario.n_intervals and not truncated
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(np.zeros(2, np.float32))


def test_infeasible_bids_are_rejected_as_no_bid(short_scenario):
    env = MarketEnv(short_scenario)
    env.reset()
    out = env.step_bid(Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=50.0,
                           power_mw=100.0))  # discharge from empty
    assert out.rejected and "below the minimum" in out.rejected
    assert out.clearing.battery_dispatch_mw == 0.0 and out.soe_mwh == 0.0
    out = env.step_bid(Bid(agent_id="battery", interval_id=1, price_aud_per_mwh=1e6,
                           power_mw=-100.0))
    assert "outside" in out.rejected
    out = env.step_bid(Bid(agent_id="battery", interval_id=7, price_aud_per_mwh=5.0,
                           power_mw=-100.0))
    assert "bid for interval 7" in out.rejected
    out = env.step_bid(Bid(agent_id="battery", interval_id=3, price_aud_per_mwh=5.0,
                           power_mw=-100.0))
    assert out.rejected is None and out.soe_mwh == pytest.approx(50.0)


def test_market_state_carries_the_horizon_forecast(short_scenario):
    env = MarketEnv(short_scenario)
    env.reset()
    state = env.market_state()
    s = short_scenario
    assert state.interval_end == "2018-06-02T00:00:00" and state.step_of_day == 47
    assert len(state.price_forecast_aud_per_mwh) == 48
    assert state.price_forecast_aud_per_mwh == tuple(s.no_battery_price_aud_per_mwh[:48])
    assert state.price_cap_aud_per_mwh == 14200.0 and state.last_clearing_price_aud_per_mwh is None
    env.step_bid(None)
    assert env.market_state().step_of_day == 0
    assert env.market_state().last_clearing_price_aud_per_mwh == s.no_battery_price_aud_per_mwh[0]
