"""The history-anchored market measured: the risk figures by hand, each forecast's error
(zero for the perfect one), the battery's price impact against its MW, and the sweep's
forecast axis."""

from __future__ import annotations

import csv
from datetime import datetime

import msgspec
import numpy as np
import pytest

from foundation.config import load_config
from foundation.records import IntervalRecord, risk
from pricemaker.sweep import sweep
from pricemaker.uncertainty import (
    forecast_errors,
    price_impact,
    write_forecast_report,
    write_impact_report,
)
from tests.conftest import REPO


def _record(end: str, price: float, mw: float) -> IntervalRecord:
    return IntervalRecord(
        interval_end=end, demand_mw=1000.0, clearing_price_aud_per_mwh=price,
        bid_price_aud_per_mwh=price, bid_power_mw=mw, dispatched_power_mw=mw,
        soe_mwh=0.0, revenue_aud=price * mw * 0.5, shield_fired=0, violation_before_shield=0,
        forecast_price_aud_per_mwh=price, supervisor_bid_power_mw=mw, unserved_mw=0.0)


def test_risk_by_hand():
    # Day 1 (intervals starting 2018-06-01): sells 100 MW at $50, buys 100 MW at $2,000 (a
    # tenth of a 14,500 cap is 1,450: a bad purchase). Day 2: sells 10 MW at -$20 (a sale
    # below zero). The first interval ends at midnight: it starts on the day before.
    records = [_record("2018-06-01T00:00:00", 50.0, 100.0),
               _record("2018-06-01T12:00:00", 2_000.0, -100.0),
               _record("2018-06-02T00:30:00", -20.0, 10.0),
               _record("2018-06-02T01:00:00", 30.0, 0.0)]
    r = risk(records, 0.5, np.full(4, 14_500.0))
    # Days: 05-31 (+2,500), 06-01 (-100,000), 06-02 (-100 and 0).
    assert r["days"] == 3
    assert r["worst_day_aud"] == -100_000.0 and r["worst_day"] == "2018-06-01"
    assert r["best_day_aud"] == 2_500.0
    assert r["daily_revenue_mean_aud"] == pytest.approx((2_500 - 100_000 - 100) / 3)
    assert r["losing_days_share"] == pytest.approx(2 / 3)
    assert r["bought_above_tenth_cap_share"] == 0.25
    assert r["sold_below_zero_share"] == 0.25
    assert risk(records, 0.5)["bought_above_tenth_cap_share"] is None  # no cap: not guessed


@pytest.fixture(scope="module")
def history_short():
    cfg = load_config(REPO / "configs" / "history.yaml")
    return msgspec.structs.replace(
        cfg, data=msgspec.structs.replace(cfg.data, end=datetime(2018, 6, 9)))


def test_forecast_errors_zero_for_the_perfect_one_and_a_report(history_short, tmp_path):
    rows = forecast_errors(history_short, ("SA1",), ("no_battery_clearing_price", "persistence",
                                                     "seasonal_day"))
    by = {r["forecast"]: r for r in rows}
    perfect = by["no_battery_clearing_price"]
    assert perfect["price_mae_horizon_aud_per_mwh"] == 0.0
    assert perfect["demand_mae_next_mw"] == 0.0
    for name in ("persistence", "seasonal_day"):
        assert by[name]["price_mae_next_aud_per_mwh"] > 0.0
        # The top 1 % are the spikes: harder to forecast than the average interval.
        assert (by[name]["price_mae_top1pct_next_aud_per_mwh"]
                > by[name]["price_mae_next_aud_per_mwh"])
    text = write_forecast_report(history_short, rows, tmp_path)
    assert "seasonal_day" in text and (tmp_path / "forecasts.csv").exists()


def test_price_impact_grows_with_the_battery_and_is_zero_without(history_short, tmp_path):
    powers = (-300.0, -100.0, 0.0, 100.0, 300.0)
    rows = price_impact(history_short, ("SA1",), powers)
    by = {r["power_mw"]: r for r in rows}
    assert by[0.0]["median_change_aud_per_mwh"] == 0.0 and by[0.0]["q75_change_aud_per_mwh"] == 0.0
    means = [by[q]["mean_change_aud_per_mwh"] for q in powers]
    assert means == sorted(means, reverse=True)  # selling more lowers the price, buying raises
    assert means[0] > 0 > means[-1]
    write_impact_report(history_short, rows, tmp_path)
    assert (tmp_path / "impact.png").stat().st_size > 10_000
    assert "+300 MW" in (tmp_path / "impact.md").read_text()


def test_sweep_has_a_forecast_axis(history_short, tmp_path):
    rows = sweep(history_short, tmp_path, regions=("SA1",), powers_mw=(300.0,),
                 durations_h=(3.43,), controllers=("mpc_dp_known",), workers=2,
                 forecasts=("no_battery_clearing_price", "seasonal_day"))
    saved = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert len(saved) == len(rows) == 2 * 2  # (mpc_dp_known, oracle) x 2 forecasts
    by = {(r["forecast"], r["controller"]): r for r in rows}
    perfect = by[("no_battery_clearing_price", "mpc_dp_known")]
    naive = by[("seasonal_day", "mpc_dp_known")]
    assert perfect["forecast_mae_aud_per_mwh"] == 0.0 < naive["forecast_mae_aud_per_mwh"]
    # The oracle does not depend on the forecast; the controller does, and a perfect
    # forecast is worth more than yesterday's prices.
    assert (by[("seasonal_day", "oracle")]["revenue_per_day_aud"]
            == by[("no_battery_clearing_price", "oracle")]["revenue_per_day_aud"])
    assert perfect["revenue_per_day_aud"] > naive["revenue_per_day_aud"]
    assert perfect["ratio_to_best_mpc"] == 1.0
    for r in (perfect, naive):
        assert r["violations_after_shield"] == 0 and r["worst_day_aud"] is not None
    assert (tmp_path / "sweep-SA1-seasonal_day.png").exists()


def test_the_scenario_ensemble_is_scored_where_it_is_whole(history_short, tmp_path):
    """Two days of errors on a one-week span: the perfect forecast's ensemble is the price
    itself (CRPS 0, every price inside its range); another's scores are above 0. With
    the default 32 days, a week has no whole ensemble: NaN, and the report says why."""
    cfg = msgspec.structs.replace(history_short, mpc=msgspec.structs.replace(
        history_short.mpc, scenario_days=2))
    rows = forecast_errors(cfg, ("SA1",), ("no_battery_clearing_price", "seasonal_day"))
    by = {r["forecast"]: r for r in rows}
    perfect, seasonal = by["no_battery_clearing_price"], by["seasonal_day"]
    assert perfect["ensemble_gates"] == perfect["intervals"] - 2 * 48  # every gate after two days
    assert perfect["price_crps_horizon_aud_per_mwh"] == 0.0
    assert perfect["price_coverage_10_90_horizon"] == 1.0
    assert perfect["spike_brier_next"] == perfect["spike_brier_point_next"] == 0.0
    assert 0.0 <= seasonal["spike_brier_next"] <= 1.0
    assert 0.0 < seasonal["price_crps_next_aud_per_mwh"]
    assert 0.0 <= seasonal["price_coverage_10_90_next"] <= 1.0
    assert seasonal["price_pinball_q50_next_aud_per_mwh"] > 0.0
    text = write_forecast_report(cfg, rows, tmp_path)
    assert "CRPS next" in text and "pinball 10 %" in text
    header = (tmp_path / "forecasts.csv").read_text().splitlines()[0]
    assert "price_crps_next_aud_per_mwh" in header
    rows = forecast_errors(history_short, ("SA1",), ("seasonal_day",))
    assert rows[0]["ensemble_gates"] == 0 and np.isnan(rows[0]["price_crps_next_aud_per_mwh"])
    assert "not longer than 32 days" in write_forecast_report(history_short, rows, tmp_path)
