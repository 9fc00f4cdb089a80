"""Forecasts known at bid time: hand-computed seasonal naive and persistence, the gap rule,
and for every forecaster the no-look-ahead property (change the future: no forecast made
before it moves) and the learned one's batch run equal to its online run."""

from __future__ import annotations

import numpy as np
import pytest

from market_emulator.forecast import (
    FORECASTERS,
    LearnedForecaster,
    Persistence,
    SeasonalNaive,
    forecast_matrix,
    make_forecaster,
)

SPD = 12  # a short day keeps the learned forecaster's two weeks of warm-up small


def _series(days: int, seed: int = 1, spikes: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A price with a daily shape, a weekly swing, noise and (``spikes``) a few spikes; a
    demand with a daily shape and noise."""
    rng = np.random.default_rng(seed)
    n = days * SPD
    step = np.arange(n) % SPD
    day = np.arange(n) // SPD
    price = (60 + 30 * np.sin(2 * np.pi * step / SPD) + 10 * (day % 7 >= 5)
             + rng.normal(0, 5, n))
    spike_at = rng.choice(n, 6, replace=False)
    if spikes:
        price[spike_at] += 2_000
    demand = 1_500 + 300 * np.cos(2 * np.pi * step / SPD) + rng.normal(0, 20, n)
    return price, demand


def test_seasonal_naive_uses_yesterday_else_the_last_value():
    fc = SeasonalNaive(steps_per_day=4)
    with pytest.raises(ValueError):
        fc.forecast(0, 2)
    for t, p in enumerate([10.0, 20.0, 30.0]):
        fc.observe(t, p, 100.0 + t)
    prices, demand, how = fc.forecast(3, 3)  # 3 has no yesterday; 4 and 5 have 0 and 1
    assert how == "seasonal_day+persistence" and prices.tolist() == [30.0, 10.0, 20.0]
    assert demand.tolist() == [102.0, 100.0, 101.0]
    fresh = SeasonalNaive(steps_per_day=4)
    fresh.observe(0, 7.0, 1.0)
    p, d, how = fresh.forecast(1, 2)
    assert (p.tolist(), d.tolist(), how) == ([7.0, 7.0], [1.0, 1.0], "persistence")
    fc.observe(3, 40.0, 103.0)
    prices, demand, how = fc.forecast(4, 6)  # a full day behind it; steps 8, 9 go back 2 days
    assert how == "seasonal_day"
    assert prices.tolist() == [10.0, 20.0, 30.0, 40.0, 10.0, 20.0]


def test_seasonal_week_and_persistence_by_hand():
    week = SeasonalNaive(steps_per_day=2, days=7)
    for t in range(14):
        week.observe(t, float(t), 0.0)
    assert week.forecast(14, 3)[0].tolist() == [0.0, 1.0, 2.0]
    per = Persistence()
    per.observe(5, 3.0, 9.0)
    p, d, how = per.forecast(6, 2)
    assert (p.tolist(), d.tolist(), how) == ([3.0, 3.0], [9.0, 9.0], "persistence")
    with pytest.raises(ValueError, match="never sees its own interval"):
        per.forecast(5, 1)
    assert per.forecast(8, 1)[0].tolist() == [3.0]  # 6 and 7 not reported: carried forward


def test_a_gap_carries_the_last_value_and_going_back_is_refused():
    fc = SeasonalNaive(steps_per_day=4)
    fc.observe(0, 10.0, 1.0)
    fc.observe(3, 40.0, 4.0)  # 1 and 2 missing (a feed with no report for them)
    assert fc.history.price == [10.0, 10.0, 10.0, 40.0]
    assert fc.forecast(4, 1)[0].tolist() == [10.0]
    with pytest.raises(ValueError, match="in order"):
        fc.observe(2, 5.0, 5.0)


@pytest.mark.parametrize("name", FORECASTERS)
def test_no_forecaster_sees_the_future(name):
    """Forecasts made at origins up to t0 are the same whatever happens from t0 on."""
    price, demand = _series(days=30)
    first, n, horizon = SPD, 28 * SPD, 2 * SPD  # origins 12 .. 347; the learned one fits
    t0 = first + 17 * SPD + 5  # after two refits of the learned one (days 14 and 21)
    runs = []
    for p, d in ((price, demand), (np.where(np.arange(price.size) >= t0, -price * 3 + 999, price),
                                   np.where(np.arange(price.size) >= t0, demand * 0.2, demand))):
        fc = make_forecaster(name, SPD, seed=0)
        runs.append(forecast_matrix(fc, p, d, first, n, horizon))
    (p0, d0, how0), (p1, d1, how1) = runs
    upto = t0 - first + 1  # rows for origins first .. t0
    np.testing.assert_array_equal(p0[:upto], p1[:upto])
    np.testing.assert_array_equal(d0[:upto], d1[:upto])
    assert how0[:upto] == how1[:upto]
    # ... and the check can fail: later forecasts do see the changed past.
    assert not np.array_equal(p0[upto:], p1[upto:])
    if name == "learned":
        assert how0[0].endswith("(learned: warming up)") and how0[-1] == "learned"


def test_learned_block_run_equals_one_origin_at_a_time():
    price, demand = _series(days=22, seed=3)
    first, n, horizon = SPD, 20 * SPD, SPD
    block = forecast_matrix(LearnedForecaster(SPD, seed=0), price, demand, first, n, horizon)
    online = LearnedForecaster(SPD, seed=0)
    for t in range(first):
        online.observe(t, price[t], demand[t])
    rows_p, rows_d = [], []
    for i in range(n):
        t = first + i
        p, d, _ = online.forecast(t, horizon)
        rows_p.append(p)
        rows_d.append(d)
        online.observe(t, price[t], demand[t])
    np.testing.assert_allclose(block[0], np.array(rows_p), rtol=0, atol=1e-9)
    np.testing.assert_allclose(block[1], np.array(rows_d), rtol=0, atol=1e-9)


def test_learned_beats_seasonal_naive_on_a_series_with_a_learnable_shape():
    """Not a measurement of the real market (``pricemaker forecasts`` is): a check that the
    learned forecaster learns at all, where its features carry the signal (a daily shape
    and a weekly swing under noise). Without spikes: an isolated spike is carried over the
    horizon by a model of the change from the last value (a known weakness, in
    docs/history.md), which on this series makes it worse than seasonal naive."""
    price, demand = _series(days=40, seed=5, spikes=False)
    first, n, horizon = 15 * SPD, 24 * SPD, SPD
    mae = {}
    for name in ("seasonal_day", "learned"):
        p, _, _ = forecast_matrix(make_forecaster(name, SPD), price, demand, first, n, horizon)
        truth = np.stack([price[first + i:first + i + horizon] for i in range(n)])
        mae[name] = float(np.mean(np.abs(p - truth)))
    assert mae["learned"] < 0.85 * mae["seasonal_day"], mae


def test_unknown_forecaster_is_named():
    with pytest.raises(ValueError, match="unknown forecast 'tomorrow'"):
        make_forecaster("tomorrow", SPD)


def test_a_level_correction_by_hand_and_never_from_the_future():
    """Pre-dispatch said 400 $/MWh a step ahead and the price came in at 100, twenty
    times: from then on a 400 forecast a step ahead is corrected by the median error,
    -300; the interval's own step (lead 0) and other levels are left alone; a price not
    yet cleared at an interval's gate (its own, or later) changes nothing of its row."""
    from market_emulator import forecast as fc

    n, h = 60, 3
    f = np.full((n, h), np.nan)
    f[:, 0] = 100.0   # the interval itself: right
    f[:, 1] = 400.0   # a step ahead: a spike that never comes
    realised = np.full(n, 100.0)
    floor, cap = np.full(n, -1000.0), np.full(n, 15000.0)
    got = fc.corrected_by_level(f, realised, floor_aud_per_mwh=floor, cap_aud_per_mwh=cap)
    np.testing.assert_array_equal(got[:, 0], 100.0)  # lead 0: its errors are 0
    assert np.isnan(got[:, 2]).all()                  # past the run: NaN stays
    # Interval i knows the errors of forecasts for intervals up to i - 1: the lead-1
    # forecasts made at 0 .. i - 2, i - 1 of them; 20 of them at i = 21.
    assert (got[:21, 1] == 400.0).all() and (got[21:, 1] == 100.0).all()
    # Never from the future: any change of the prices from interval i on leaves rows
    # 0 .. i as they were.
    for i in (5, 21, 40):
        other = realised.copy()
        other[i:] = 9999.0
        moved = fc.corrected_by_level(f, other, floor_aud_per_mwh=floor, cap_aud_per_mwh=cap)
        np.testing.assert_array_equal(moved[:i + 1], got[:i + 1])
    # Within the floor and the cap in force.
    low_cap = np.full(n, 50.0)
    assert np.nanmax(fc.corrected_by_level(f, realised, floor_aud_per_mwh=floor,
                                           cap_aud_per_mwh=low_cap)) == 50.0
