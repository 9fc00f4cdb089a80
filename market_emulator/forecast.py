"""Forecasts known at bid time: what the market publishes of the next intervals' price and
demand, from what it has seen before the interval it forecasts.

Every forecaster is online: :meth:`Forecaster.observe` takes interval t's published
price and demand once it has cleared, :meth:`Forecaster.forecast` gives intervals
t .. t + H - 1 from what was observed before t, never later (tested by changing the
future and seeing no forecast move). The emulator runs them over its data; the real-feed
adapter over its stream; the same classes.

- ``persistence``: the last observed value, for every step;
- ``seasonal_day`` / ``seasonal_week``: the value at the same time of day one day (one
  week) earlier, going back another period when that is still in the future; persistence
  where the history is too short;
- ``learned``: gradient-boosted trees (scikit-learn's ``HistGradientBoostingRegressor``
  on the absolute error, i.e. a median forecast, robust to the price spikes that a
  squared error would chase), one model for the price and one for the demand, each a
  direct multi-step model (the step ahead is a feature) of the change from the last
  value observed (so that an interval ahead starts from persistence, hard to beat there,
  and a day ahead learns the day's shape; on SA1 this was better than the level for the
  next interval and for the top 1 % of prices, a little worse over the whole day).
  Features of a target interval t + h forecast at t: h, the time of day (sin, cos), the
  day of the week, the last value observed, the value at the same time on the most
  recent observed day and a week earlier, and the mean of the last day observed. Trained
  on steps up to a day ahead (the default horizon; a longer one is forecast as a day).
  Refitted every ``refit_every`` intervals (a week) on all it has observed; seasonal naive
  (a day) until it has ``min_history`` intervals (two weeks). Why this one: scikit-learn
  is a well-kept library (the one dependency this adds), trees need no feature scaling,
  it is deterministic given its seed and one thread, and a median-loss tree ensemble is
  a usual strong baseline for electricity prices; it must beat seasonal naive on MAE
  (measured: ``pricemaker forecasts``).

The paper's forecast, ``no_battery_clearing_price``, is perfect foresight of the
no-battery price and of the demand: only the emulator can give it (it knows the future),
and it is not one of these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

__all__ = ["FORECASTERS", "Forecaster", "LearnedForecaster", "Persistence", "SeasonalNaive",
           "corrected_by_level", "forecast_matrix", "make_forecaster"]

FORECASTERS: tuple[str, ...] = ("persistence", "seasonal_day", "seasonal_week", "learned")
"""The forecasters known at bid time (``mpc.forecast``), beside the paper's perfect one."""


class Forecaster(Protocol):
    name: str
    history: _History
    """What it has observed (``history.ready``: anything; ``history.price[-1]``: the last
    price)."""

    def observe(self, t: int, price_aud_per_mwh: float, demand_mw: float) -> None:
        """Interval t's published price and demand (t increases by one each call)."""
        ...

    def forecast(self, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray, str]:
        """Price and demand for t .. t + horizon - 1 from what was observed before t, and
        which method gave them."""
        ...


@dataclass
class _History:
    """What has been observed: values by interval index (contiguous from ``first``)."""

    first: int | None = None
    price: list[float] = field(default_factory=list)
    demand: list[float] = field(default_factory=list)

    def add(self, t: int, price: float, demand: float) -> None:
        if self.first is None:
            self.first = t
        expected = self.first + len(self.price)
        if t < expected:
            raise ValueError(f"interval {t} observed, expected {expected} or later: "
                             "forecasters take every interval once, in order")
        self._carry_to(t - 1)
        self.price.append(float(price))
        self.demand.append(float(demand))

    def _carry_to(self, t: int) -> None:
        """A gap up to interval t (the real feed skips intervals it has no report for): the
        missing intervals carry the last value forward, for the forecasters' arithmetic
        only."""
        for _ in range(t - self.last):
            self.price.append(self.price[-1])
            self.demand.append(self.demand[-1])

    def up_to(self, t: int) -> None:
        """Ready to forecast from t: nothing at or after t observed (else the forecast would
        see the future: refused), and a gap since the last observed carried forward."""
        if self.first is None:
            raise ValueError(f"forecast for {t}: nothing observed yet")
        if self.last >= t:
            raise ValueError(f"forecast for {t} asked after interval {self.last} was observed: "
                             "a forecast known at bid time never sees its own interval")
        self._carry_to(t - 1)

    @property
    def ready(self) -> bool:
        """At least one interval observed: something to forecast from."""
        return self.first is not None

    @property
    def last(self) -> int:
        """The last interval observed (first - 1 when none)."""
        return (self.first or 0) + len(self.price) - 1

    def get(self, series: list[float], t: int) -> float | None:
        if self.first is None or t < self.first or t > self.last:
            return None
        return series[t - self.first]


@dataclass
class Persistence:
    name: str = "persistence"
    history: _History = field(default_factory=_History)

    def observe(self, t: int, price_aud_per_mwh: float, demand_mw: float) -> None:
        self.history.add(t, price_aud_per_mwh, demand_mw)

    def forecast(self, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray, str]:
        h = self.history
        h.up_to(t)
        return (np.full(horizon, h.price[-1]), np.full(horizon, h.demand[-1]), self.name)


@dataclass
class SeasonalNaive:
    """The same time of day ``days`` days earlier (further back while that is not yet
    observed); persistence where the history is too short."""

    steps_per_day: int
    days: int = 1
    name: str = ""
    history: _History = field(default_factory=_History)

    def __post_init__(self) -> None:
        self.name = self.name or ("seasonal_day" if self.days == 1 else
                                  "seasonal_week" if self.days == 7 else
                                  f"seasonal_{self.days}d")

    def observe(self, t: int, price_aud_per_mwh: float, demand_mw: float) -> None:
        self.history.add(t, price_aud_per_mwh, demand_mw)

    def forecast(self, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray, str]:
        h = self.history
        h.up_to(t)
        period = self.days * self.steps_per_day
        prices, demand, naive = np.empty(horizon), np.empty(horizon), 0
        for k in range(horizon):
            src = t + k - period
            while src >= t:
                src -= period
            p = h.get(h.price, src)
            if p is None:
                prices[k], demand[k] = h.price[-1], h.demand[-1]
            else:
                prices[k], demand[k] = p, h.get(h.demand, src)
                naive += 1
        how = (self.name if naive == horizon else "persistence" if naive == 0
               else f"{self.name}+persistence")
        return prices, demand, how


_LAST = 4
"""The column of the last observed value in :meth:`LearnedForecaster._features`."""


class LearnedForecaster:
    """Gradient-boosted median forecasts of price and demand, refitted on the past."""

    name = "learned"

    def __init__(self, steps_per_day: int, *, weekday_of_first: int = 0, seed: int = 0,
                 refit_every: int | None = None, min_history: int | None = None,
                 max_rows: int = 20_000):
        self.spd = steps_per_day
        self.weekday_of_first = weekday_of_first
        """The day of the week (Monday 0) of the first interval observed."""
        self.seed = seed
        self.refit_every = refit_every or 7 * steps_per_day
        self.min_history = min_history or 14 * steps_per_day
        self.max_rows = max_rows
        self.history = _History()
        self.fallback = SeasonalNaive(steps_per_day, 1, history=self.history)
        self._models: tuple | None = None
        self._fitted_at: int | None = None

    def observe(self, t: int, price_aud_per_mwh: float, demand_mw: float) -> None:
        self.history.add(t, price_aud_per_mwh, demand_mw)

    # -------------------------------------------------------------- features
    def _features(self, x: np.ndarray, t: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Rows of features for targets t + k forecast at t (``x``: the observed series,
        index 0 = the first interval observed; every index used is < t)."""
        spd, first = self.spd, self.history.first or 0
        target = t + k
        local_t = t - first
        step = target % spd
        angle = 2 * math.pi * step / spd
        weekday = ((target - first) // spd + self.weekday_of_first) % 7
        last = x[local_t - 1]
        back = spd * ((k // spd) + 1)  # the same time of day on the most recent past day
        day = x[local_t + k - back]
        week_src = local_t + k - 7 * spd
        week = np.where(week_src <= local_t - 1, x[np.clip(week_src, 0, None)], day)
        cums = np.concatenate([[0.0], np.cumsum(x)])
        mean_day = (cums[local_t] - cums[local_t - spd]) / spd
        return np.column_stack([k, np.sin(angle), np.cos(angle), weekday, last, day, week,
                                mean_day])

    def _fit(self, upto: int) -> None:
        """Fit both models on every (origin, step) whose target was observed before
        ``upto``, origins with a week of history behind them (subsampled, seeded)."""
        from sklearn.ensemble import HistGradientBoostingRegressor
        from threadpoolctl import threadpool_limits

        first = self.history.first or 0
        n = upto - first
        spd = self.spd
        origins = np.arange(first + 7 * spd + 1, upto)
        steps = np.arange(spd)  # a day ahead (the default horizon); beyond: as a day
        t, k = np.meshgrid(origins, steps, indexing="ij")
        t, k = t.ravel(), k.ravel()
        keep = t + k < upto
        t, k = t[keep], k[keep]
        rng = np.random.default_rng(self.seed + upto)
        if t.size > self.max_rows:
            pick = np.sort(rng.choice(t.size, self.max_rows, replace=False))
            t, k = t[pick], k[pick]
        models = []
        for series in (self.history.price, self.history.demand):
            x = np.asarray(series[:n], dtype=float)
            features = self._features(x, t, k)
            # The change from the last value observed: near steps then start from
            # persistence (hard to beat an interval ahead), far ones learn the day's shape.
            y = x[t + k - first] - features[:, _LAST]
            model = HistGradientBoostingRegressor(loss="absolute_error", max_iter=100,
                                                  learning_rate=0.1, max_leaf_nodes=31,
                                                  early_stopping=False, random_state=self.seed)
            with threadpool_limits(1):  # the same trees whatever the machine's threads
                model.fit(features, y)
            models.append(model)
        self._models = (models[0], models[1])
        self._fitted_at = upto

    def _refit_point(self, t: int) -> int | None:
        """The refit in force for a forecast at t: the latest multiple of ``refit_every``
        (counted from the first interval) at or before t with enough history."""
        first = self.history.first or 0
        if t - first < self.min_history:
            return None
        return first + ((t - first) // self.refit_every) * self.refit_every

    def forecast(self, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray, str]:
        h = self.history
        h.up_to(t)
        if self._refit_point(t) is None:
            p, d, how = self.fallback.forecast(t, horizon)
            return p, d, f"{how} (learned: warming up)"
        p, d = self.predict_block(np.asarray(h.price), np.asarray(h.demand), np.array([t]),
                                  horizon)
        return p[0], d[0], self.name

    def predict_block(self, price: np.ndarray, demand: np.ndarray, ts: np.ndarray,
                      horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Forecasts at every origin of ``ts`` (one refit in force for all of them), from
        series indexed like the history (index 0 = the first interval observed; only
        values before each origin are read)."""
        from threadpoolctl import threadpool_limits

        point = self._refit_point(int(ts[0]))
        assert point is not None and self._refit_point(int(ts[-1])) == point
        if self._fitted_at != point:
            self._fit(point)
        assert self._models is not None
        t = np.repeat(ts, horizon)
        k = np.tile(np.arange(horizon), ts.size)
        out = []
        for model, series in zip(self._models, (price, demand), strict=True):
            with threadpool_limits(1):
                f = self._features(np.asarray(series, float), t, k)
                out.append((model.predict(f) + f[:, _LAST]).reshape(ts.size, horizon))
        return out[0], out[1]


def make_forecaster(name: str, steps_per_day: int, *, seed: int = 0,
                    weekday_of_first: int = 0) -> Forecaster:
    """The forecaster ``name`` (one of :data:`FORECASTERS`); ``weekday_of_first``: the day
    of the week (Monday 0) of the first interval it will observe (the learned one's
    feature)."""
    if name == "persistence":
        return Persistence()
    if name == "seasonal_day":
        return SeasonalNaive(steps_per_day, 1)
    if name == "seasonal_week":
        return SeasonalNaive(steps_per_day, 7)
    if name == "learned":
        return LearnedForecaster(steps_per_day, seed=seed, weekday_of_first=weekday_of_first)
    raise ValueError(f"unknown forecast {name!r} (known: {', '.join(FORECASTERS)})")


def forecast_matrix(forecaster: Forecaster, price: np.ndarray, demand: np.ndarray, first: int,
                    n: int, horizon: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Run ``forecaster`` over a series: observe rows 0 .. first + i - 1, forecast row
    first + i, for i in 0 .. n - 1. Returns (n, horizon) price and demand forecasts and
    each row's method. ``first`` >= 1: at least one row is observed before the first
    forecast."""
    if first < 1:
        raise ValueError("a forecast known at bid time needs at least one interval observed "
                         "before the first one forecast (the data start before data.start)")
    p_out = np.empty((n, horizon))
    d_out = np.empty((n, horizon))
    how: list[str] = []
    for t in range(first):
        forecaster.observe(t, float(price[t]), float(demand[t]))
    block = getattr(forecaster, "predict_block", None)
    i = 0
    while i < n:
        t = first + i
        point = forecaster._refit_point(t) if block is not None else None  # type: ignore[attr-defined]
        if point is None:
            p, d, source = forecaster.forecast(t, horizon)
            p_out[i], d_out[i] = p, d
            how.append(source)
            forecaster.observe(t, float(price[t]), float(demand[t]))
            i += 1
            continue
        # Every origin under the same refit at once (the same numbers as one at a time:
        # the features read only what was observed before each origin).
        end = i
        while end < n and forecaster._refit_point(first + end) == point:  # type: ignore[attr-defined]
            end += 1
        ts = first + np.arange(i, end)
        p, d = block(np.asarray(price, float), np.asarray(demand, float), ts, horizon)
        p_out[i:end], d_out[i:end] = p, d
        how += [forecaster.name] * (end - i)
        for t in ts:
            forecaster.observe(int(t), float(price[t]), float(demand[t]))
        i = end
    return p_out, d_out, how


LEVEL_EDGES_AUD_PER_MWH = (0.0, 50.0, 100.0, 150.0, 300.0, 1000.0)
"""The price levels a pre-dispatch error is learned by: below 0, 0-50, ..., above 1,000."""
LEVEL_LEAD_EDGES = (1, 6, 24)
"""The leads (intervals ahead) the error is learned apart for: the interval itself,
the next 2.5 hours, the rest of the day, beyond (pre-dispatch's first period is close
to right; its day-ahead spikes are not)."""
LEVEL_MIN_SAMPLES = 20
"""A cell's correction is used once it rests on this many errors (else none)."""


def corrected_by_level(forecast: np.ndarray, realised: np.ndarray, *,
                       floor_aud_per_mwh: np.ndarray, cap_aud_per_mwh: np.ndarray
                       ) -> np.ndarray:
    """AEMO's pre-dispatch with its error learned by price level, known at bid time.

    ``forecast[i, h]`` is the price forecast at interval ``i``'s gate for interval
    ``i + h`` (NaN past the run), ``realised[j]`` the price interval ``j`` cleared at.
    Interval ``i``'s row is corrected by what was known at its gate (the end of interval
    ``i - 1``): every earlier forecast of an interval up to ``i - 1`` against its price.
    Each value moves by the median error (realised - forecast) of the forecasts at its
    lead and level (:data:`LEVEL_LEAD_EDGES`, :data:`LEVEL_EDGES_AUD_PER_MWH`), once that
    cell has :data:`LEVEL_MIN_SAMPLES`; within each interval's floor and cap. Pre-dispatch
    over-forecasts spikes (SA1, January 2021: its top 1 % error is 935 $/MWh): the
    correction learns how much. The median, not the mean: one realised spike does not
    drag a level."""
    n, horizon = forecast.shape
    edges = np.asarray(LEVEL_EDGES_AUD_PER_MWH)
    leads = np.searchsorted(np.asarray(LEVEL_LEAD_EDGES), np.arange(horizon), side="right")
    n_lead, n_level = len(LEVEL_LEAD_EDGES) + 1, edges.size + 1
    errors: list[list[float]] = [[] for _ in range(n_lead * n_level)]
    out = forecast.copy()
    shift = np.zeros(n_lead * n_level)
    for i in range(n):
        j = i - 1  # the interval whose price became known at this gate
        if j >= 0:
            for h in range(min(horizon, j + 1)):
                f = forecast[j - h, h]
                if math.isfinite(f):
                    cell = leads[h] * n_level + int(np.searchsorted(edges, f, side="right"))
                    errors[cell].append(float(realised[j]) - float(f))
            shift = np.array([float(np.median(e)) if len(e) >= LEVEL_MIN_SAMPLES else 0.0
                              for e in errors])
        row = forecast[i]
        ok = np.isfinite(row)
        cells = leads * n_level + np.searchsorted(edges, np.where(ok, row, 0.0), side="right")
        corrected = row + shift[cells]
        lo = floor_aud_per_mwh[min(i, floor_aud_per_mwh.size - 1)]
        hi = cap_aud_per_mwh[min(i, cap_aud_per_mwh.size - 1)]
        out[i] = np.where(ok, np.clip(corrected, lo, hi), np.nan)
    return out
