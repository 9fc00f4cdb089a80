"""Price scenarios known at bid time (:mod:`bidder.scenarios`): hand-computed paths, the
warm-up, the cap and floor, and the no-look-ahead property for every scenario of every
forecaster's ensemble (change the future: no scenario made before it moves)."""

from __future__ import annotations

import numpy as np
import pytest

from bidder.scenarios import ErrorScenarios, ensemble_matrix
from market_emulator.forecast import FORECASTERS, forecast_matrix, make_forecaster

SPD = 12


def test_paths_by_hand():
    """Two intervals a day, a horizon of three. Gate 0 forecasts [10, 20, 30]; the prices
    turn out 15, 25: its errors are +5 (lead 0) and +5 (lead 1). At gate 2 (one day
    later, the same time of day) the forecast [50, 60, 70] gets those errors added; lead 2
    (interval 2, not cleared at gate 2) gets none."""
    sc = ErrorScenarios(steps_per_day=2, horizon=3, days=2)
    sc.observe_forecast(0, np.array([10.0, 20.0, 30.0]))
    sc.observe_price(0, 15.0)
    sc.observe_forecast(1, np.array([30.0, 40.0, 50.0]))
    sc.observe_price(1, 25.0)
    # A price given before its gate cannot leak into that gate's paths.
    sc.observe_price(2, 1_000.0)
    sc.observe_forecast(2, np.array([50.0, 60.0, 70.0]))
    paths = sc.paths(2, np.array([50.0, 60.0, 70.0]), floor_aud_per_mwh=-1000.0,
                     cap_aud_per_mwh=14_200.0)
    np.testing.assert_array_equal(paths, [[55.0, 65.0, 70.0]])
    # At gate 3: origin 1's errors: lead 0 (interval 1) 25 - 30 = -5, lead 1 (interval 2)
    # 1000 - 40 = +960, lead 2 (interval 3, not cleared) none; capped at 100.
    sc.observe_forecast(3, np.array([0.0, 0.0, 0.0]))
    paths = sc.paths(3, np.array([0.0, 0.0, 0.0]), floor_aud_per_mwh=-1.0,
                     cap_aud_per_mwh=100.0)
    np.testing.assert_array_equal(paths, [[-1.0, 100.0, 0.0]])


def test_before_any_day_the_forecast_alone_and_then_one_scenario_a_day():
    sc = ErrorScenarios(steps_per_day=4, horizon=2, days=3)
    f = np.array([1.0, 2.0])
    for t in range(4 * 5):
        sc.observe_forecast(t, f)
        p = sc.paths(t, f, floor_aud_per_mwh=-1e3, cap_aud_per_mwh=1e4)
        assert p.shape == (min(max(t // 4, 1), 3), 2)
        if t < 4:
            np.testing.assert_array_equal(p, f[None, :])
        sc.observe_price(t, 3.0)


def test_gates_come_in_order():
    sc = ErrorScenarios(steps_per_day=2, horizon=2)
    sc.observe_forecast(5, np.zeros(2))
    with pytest.raises(ValueError, match="in order"):
        sc.observe_forecast(5, np.zeros(2))
    with pytest.raises(ValueError, match=">= 1"):
        ErrorScenarios(steps_per_day=0, horizon=2)


def _series(days: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = days * SPD
    step = np.arange(n) % SPD
    price = 60 + 30 * np.sin(2 * np.pi * step / SPD) + rng.normal(0, 5, n)
    price[rng.choice(n, 6, replace=False)] += 2_000
    demand = 1_500 + 300 * np.cos(2 * np.pi * step / SPD) + rng.normal(0, 20, n)
    return price, demand


@pytest.mark.parametrize("name", FORECASTERS)
def test_no_scenario_sees_the_future(name):
    """Every scenario of the ensemble at gates up to t0 is the same whatever the prices are
    from t0 on, for every forecaster's ensemble; and the check can fail."""
    price, demand = _series(days=24)
    first, n, horizon = SPD, 22 * SPD, 2 * SPD
    t0 = first + 17 * SPD + 5
    runs = []
    for p in (price, np.where(np.arange(price.size) >= t0, -price * 3 + 999, price)):
        fp, _, _ = forecast_matrix(make_forecaster(name, SPD, seed=0), p, demand, first, n,
                                   horizon)
        runs.append(ensemble_matrix(fp, p[first:first + n], steps_per_day=SPD, days=8,
                                    floor_aud_per_mwh=np.full(n, -1000.0),
                                    cap_aud_per_mwh=np.full(n, 14_200.0)))
    upto = t0 - first + 1
    np.testing.assert_array_equal(runs[0][:upto], runs[1][:upto])
    assert not np.array_equal(runs[0][upto:], runs[1][upto:], equal_nan=True)


def test_the_ensemble_holds_the_errors_of_past_days_at_the_same_time_of_day():
    """A spike on one day at one time: every later gate at that time of day, within the
    kept days, has one scenario carrying it, at lead 0; the others do not."""
    n, spd, days = 10 * 4, 4, 5
    realised = np.full(n, 50.0)
    realised[9] = 5_000.0  # day 2, third interval
    forecast = np.full((n, 2), 50.0)
    ens = ensemble_matrix(forecast, realised, steps_per_day=spd, days=days,
                          floor_aud_per_mwh=np.full(n, -1000.0),
                          cap_aud_per_mwh=np.full(n, 14_200.0))
    for t in range(12, n):
        lead0 = ens[t, :, 0]
        spikes = int(np.sum(lead0 == 5_000.0))
        expect = 1 if (t % spd == 1 and 9 < t <= 9 + days * spd) else 0
        assert spikes == expect, t
    # Lead 1 of the origin one interval earlier (8) also saw the spike.
    assert ens[12, 0, 1] == 5_000.0


def test_an_ensemble_of_exchangeable_errors_covers_as_its_days_allow():
    """Errors drawn alike every day (noise about a flat forecast): the ensemble's 10-90 %
    range holds the price as often as the range of 32 draws holds a 33rd. Linear
    quantiles of 32 sit at order statistics 4.1 and 28.9, which hold a new draw with
    probability (28.9 - 4.1) / 33 = 0.75, not 0.80 (a known small-ensemble shortfall,
    reported beside the scores); a look at the future would cover more, a wrong lead or
    time of day less."""
    rng = np.random.default_rng(0)
    spd, days, n = 12, 32, 200 * 12
    forecast = np.full((n, 3), 50.0)
    realised = 50.0 + rng.standard_t(3, n) * 10.0
    ens = ensemble_matrix(forecast, realised, steps_per_day=spd, days=days,
                          floor_aud_per_mwh=np.full(n, -1000.0),
                          cap_aud_per_mwh=np.full(n, 14_200.0))[days * spd:n - 2]
    obs = realised[days * spd:n - 2]
    q10, q90 = np.quantile(ens[:, :, 0], (0.1, 0.9), axis=1)
    covered = float(np.mean((obs >= q10) & (obs <= q90)))
    assert abs(covered - (28.9 - 4.1) / 33) < 0.03, covered
