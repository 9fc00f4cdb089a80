"""The market-power sweep on a short span: the grid, its figures and what they mean."""

from __future__ import annotations

import csv
from datetime import datetime

import msgspec
import pytest

from pricemaker.sweep import sized, sweep, sweep_table


def short(paper_config):
    data = msgspec.structs.replace(paper_config.data, start=datetime(2018, 6, 2),
                                   end=datetime(2018, 6, 6))
    return msgspec.structs.replace(paper_config, data=data)


def test_sized_battery_keeps_everything_else(paper_config):
    cfg = sized(paper_config, "VIC1", 100.0, 2.0)
    assert (cfg.battery.max_discharge_mw, cfg.battery.max_charge_mw,
            cfg.battery.energy_capacity_mwh) == (100.0, 100.0, 200.0)
    assert cfg.data.region == "VIC1" and cfg.market == paper_config.market


def test_sweep_grid_csv_and_plots(paper_config, tmp_path):
    rows = sweep(short(paper_config), tmp_path, regions=("SA1",), powers_mw=(50.0, 300.0),
                 durations_h=(2.0,), controllers=("mpc", "mpc_pm_known", "residual_ac"),
                 workers=2, seeds=2)
    saved = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    # Two sizes x (mpc, mpc_pm_known, the learner's supervisor added, the learner on two
    # seeds, the oracle).
    assert len(saved) == len(rows) == 2 * 6
    for power in (50.0, 300.0):
        learner = [r for r in rows if r["power_mw"] == power and r["controller"] == "residual_ac"]
        sup = next(r for r in rows if r["power_mw"] == power
                   and r["controller"] == "mpc_dp_learned")
        assert [r["seed"] for r in learner] == [0, 1]
        for r in learner:
            assert r["learns"] == "policy" and r["supervisor"] == "mpc_dp_learned"
            assert r["ratio_to_supervisor"] == pytest.approx(
                r["revenue_per_day_aud"] / sup["revenue_per_day_aud"])
    assert (tmp_path / "sweep-SA1.png").stat().st_size > 10_000
    for power in (50.0, 300.0):
        at = {r["controller"]: r for r in rows if r["power_mw"] == power}
        oracle = at["oracle"]["revenue_per_day_aud"]
        for c in ("mpc", "mpc_pm_known"):
            assert at[c]["ratio_to_oracle"] == pytest.approx(at[c]["revenue_per_day_aud"] / oracle)
            assert at[c]["revenue_per_day_aud"] <= oracle * 1.01  # the oracle is the ceiling
            assert 0.0 <= at[c]["cleared_share"] <= 1.0
            assert at[c]["violations_after_shield"] == 0
    big = {r["controller"]: r for r in rows if r["power_mw"] == 300.0}
    small = {r["controller"]: r for r in rows if r["power_mw"] == 50.0}
    # A bigger battery moves the price more when the price-taker dispatches it.
    assert big["mpc"]["price_impact_aud_per_mwh"] > small["mpc"]["price_impact_aud_per_mwh"]


def test_sweep_on_the_five_minute_scenario(tmp_path):
    """configs/paper-5min.yaml (H = 288, PIQP) in the sweep, on its first day: the
    paper's battery's MPC row is the in-process run's revenue, and the exact MPC beats it
    under the oracle's ceiling."""
    import json

    from foundation.config import load_config
    from pricemaker.simulate import simulate
    from tests.conftest import REPO

    five = load_config(REPO / "configs" / "paper-5min.yaml")
    five = msgspec.structs.replace(five, data=msgspec.structs.replace(
        five.data, end=datetime(2018, 6, 3)))
    rows = sweep(five, tmp_path / "sweep", regions=("SA1",), powers_mw=(300.0,),
                 durations_h=(1029.0 / 300.0,), controllers=("mpc", "mpc_dp_learned"),
                 workers=2, seeds=1)
    at = {r["controller"]: r for r in rows}
    simulate(five, "mpc", tmp_path / "sim", figures=False)
    alone = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert alone["intervals"] == 289
    assert at["mpc"]["revenue_per_day_aud"] == pytest.approx(alone["revenue_per_day_aud"],
                                                             rel=1e-12)
    assert at["mpc"]["revenue_per_day_aud"] < at["mpc_dp_learned"]["revenue_per_day_aud"] \
        <= at["oracle"]["revenue_per_day_aud"] * 1.01


def _history_on_yesterdays_prices(end: datetime):
    """The history market from 2018-06-02 to ``end`` on the seasonal_day forecast."""
    from foundation.config import load_config
    from tests.conftest import REPO

    cfg = load_config(REPO / "configs" / "history.yaml")
    return msgspec.structs.replace(
        cfg, data=msgspec.structs.replace(cfg.data, start=datetime(2018, 6, 2), end=end),
        mpc=msgspec.structs.replace(cfg.mpc, forecast="seasonal_day"))


def test_the_bids_axis_runs_each_controller_under_the_forms_it_makes(tmp_path):
    """``--bids pair curve supply bands`` on the history market: the exact MPCs under every form
    (the rows say which), the price-taker MPC under the pair only, the same oracle."""
    rows = sweep(_history_on_yesterdays_prices(datetime(2018, 6, 4)), tmp_path,
                 regions=("SA1",), powers_mw=(300.0,), durations_h=(3.43,),
                 controllers=("mpc", "mpc_dp_known"), workers=2,
                 bids=("pair", "curve", "supply", "bands"))
    got = {(r["bids"], r["controller"]): r for r in rows}
    assert set(got) == {("pair", "mpc"), ("pair", "mpc_dp_known"), ("pair", "oracle"),
                        ("curve", "mpc_dp_known"), ("curve", "oracle"),
                        ("supply", "mpc_dp_known"), ("supply", "oracle"),
                        ("bands", "mpc_dp_known"), ("bands", "oracle")}
    forms = ("pair", "curve", "supply", "bands")
    assert len({got[(b, "oracle")]["revenue_per_day_aud"] for b in forms}) == 1
    dp = [got[(b, "mpc_dp_known")]["revenue_per_day_aud"] for b in forms]
    assert len(set(dp)) == 4  # four different bids, four different outcomes
    assert all(got[(b, "mpc_dp_known")]["violations_after_shield"] == 0 for b in forms)
    saved = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert {r["bids"] for r in saved} == set(forms)


def test_the_uncertainty_axis_runs_only_the_planners_that_take_it(tmp_path):
    """``--uncertainty none error_scenarios``: the exact MPC under both (a forecast that
    misses: different runs), the price-taker MPC under ``none`` only, the same oracle."""
    rows = sweep(_history_on_yesterdays_prices(datetime(2018, 6, 5)), tmp_path,
                 regions=("SA1",), powers_mw=(300.0,), durations_h=(3.43,),
                 controllers=("mpc", "mpc_dp_known"), workers=2,
                 uncertainty=("none", "error_scenarios"))
    got = {(r["uncertainty"], r["controller"]): r for r in rows}
    assert set(got) == {("none", "mpc"), ("none", "mpc_dp_known"), ("none", "oracle"),
                        ("error_scenarios", "mpc_dp_known"), ("error_scenarios", "oracle")}
    assert (got[("none", "oracle")]["revenue_per_day_aud"]
            == got[("error_scenarios", "oracle")]["revenue_per_day_aud"])
    assert (got[("none", "mpc_dp_known")]["revenue_per_day_aud"]
            != got[("error_scenarios", "mpc_dp_known")]["revenue_per_day_aud"])
    saved = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert {r["uncertainty"] for r in saved} == {"none", "error_scenarios"}
    assert "error_scenarios" in sweep_table(rows)


def test_the_gap_to_the_oracle_is_split_at_the_spikes(tmp_path):
    """Each row's gap in the spikes (no-battery price at least $300) and outside them add
    up to the oracle's revenue per day minus the row's; the spikes' share of the span is
    the point's, from the no-battery prices."""
    import numpy as np

    from market_emulator.scenario import build_scenario

    cfg = _history_on_yesterdays_prices(datetime(2018, 6, 5))
    rows = sweep(cfg, tmp_path, regions=("SA1",), powers_mw=(300.0,), durations_h=(3.43,),
                 controllers=("mpc_dp_known",), workers=1, bids=("pair", "curve"))
    scenario = build_scenario(cfg)
    spikes = scenario.no_battery_price_aud_per_mwh[:scenario.n_intervals] >= 300.0
    assert spikes.any() and not spikes.all()  # (the span has spikes, and other intervals)
    oracle = next(r for r in rows if r["controller"] == "oracle")["revenue_per_day_aud"]
    for r in rows:
        assert r["spike_intervals_share"] == pytest.approx(float(np.mean(spikes)))
        assert (r["gap_in_spikes_aud_per_day"] + r["gap_outside_spikes_aud_per_day"]
                == pytest.approx(oracle - r["revenue_per_day_aud"], abs=1e-6))
    dp = [r for r in rows if r["controller"] == "mpc_dp_known"]
    assert len({r["gap_in_spikes_aud_per_day"] for r in dp}) == 2  # two bids, two gaps
    assert "lost in spikes" in sweep_table(rows)
    # One battery: its figure is each controller by bid form (nothing to draw against power).
    assert (tmp_path / "sweep-SA1.png").stat().st_size > 10_000
