"""Price scenarios known at bid time: the published point forecast plus the errors the
same forecast made on earlier days, at the same time of day and the same lead.

A point forecast says nothing of how often the price spikes; its own past errors do. At
interval t's gate, for each of the last ``days`` days d (origin s = t - d x steps per
day: the same time of day), the forecast published at s missed interval s + h by

    e_s(h) = price(s + h) - forecast_s(h)        (known once s + h has cleared, s + h < t)

and scenario d of the horizon is

    path_d(h) = clip(forecast_t(h) + e_s(h), floor, cap)     h = 0 .. H - 1

(an error not yet known, or of a lead the origin's forecast did not reach, counts as 0).
The ensemble is the forecast's empirical error distribution per lead and time of day,
as conformal residuals are, kept as whole days so that a path keeps the shape of a real
day's miss (a spike lasts an hour, not one interval): a spike that came on 2 of the last
32 days at 18:00 is a 1 in 16 scenario at 18:00 today. Nothing is drawn at random: the
scenarios are the past, in order, so a run is the same bit for bit wherever it runs.

What the bidder calls the price (:meth:`ErrorScenarios.observe_price`) is its estimate of
the price without itself (the clearing price minus its own modelled impact): a forecast
is of the market without the battery, and so is its error.

:func:`ensemble_matrix` runs the same class over a whole span (the forecast scores of
``pricemaker forecasts``), so the scores are those of the ensemble the bidder plans on.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ErrorScenarios", "ensemble_matrix"]


class ErrorScenarios:
    """Past errors of the published forecast, by lead, for the last ``days`` days."""

    def __init__(self, steps_per_day: int, horizon: int, days: int = 32):
        if steps_per_day < 1 or horizon < 1 or days < 1:
            raise ValueError(f"steps_per_day, horizon and days must be >= 1 "
                             f"(got {steps_per_day}, {horizon}, {days})")
        self.steps_per_day = steps_per_day
        self.horizon = horizon
        self.days = days
        # A ring of origins: every gate of the last `days` days and a horizon more.
        self._size = (days + 1) * steps_per_day + horizon
        self._origin = np.full(self._size, -1, dtype=np.int64)
        """The gate (interval id) each slot holds (-1: none)."""
        self._forecast = np.full((self._size, horizon), np.nan)
        self._error = np.full((self._size, horizon), np.nan)
        self._latest_gate = -1

    def observe_forecast(self, t: int, forecast_aud_per_mwh: np.ndarray) -> None:
        """The forecast published at interval t's gate (index 0: interval t)."""
        t = int(t)
        if t <= self._latest_gate:
            raise ValueError(f"forecast for gate {t} after gate {self._latest_gate}: "
                             "gates come in order, each once")
        f = np.asarray(forecast_aud_per_mwh, float)[:self.horizon]
        slot = t % self._size
        self._origin[slot] = t
        self._forecast[slot] = np.nan
        self._forecast[slot, :f.size] = f
        self._error[slot] = np.nan
        self._latest_gate = t

    def observe_price(self, j: int, price_aud_per_mwh: float) -> None:
        """Interval j's price (without the battery) once it has cleared: the error of every
        kept forecast that reached j."""
        j = int(j)
        # (A price given too early cannot leak: paths() reads only the errors of intervals
        # before its gate.)
        if not np.isfinite(price_aud_per_mwh):
            return
        h = np.arange(self.horizon)
        s = j - h
        slots = s % self._size
        mine = self._origin[slots] == s
        rows, leads = slots[mine], h[mine]
        self._error[rows, leads] = price_aud_per_mwh - self._forecast[rows, leads]

    def paths(self, t: int, forecast_aud_per_mwh: np.ndarray, *, floor_aud_per_mwh: float,
              cap_aud_per_mwh: float) -> np.ndarray:
        """Scenarios of the horizon published at t's gate, (days kept, H): one per past day
        with a forecast kept, most recent first; the forecast alone (1, H) before any."""
        f = np.asarray(forecast_aud_per_mwh, float)
        width = min(f.size, self.horizon)
        d = np.arange(1, self.days + 1)
        s = int(t) - d * self.steps_per_day
        slots = s % self._size
        kept = (s >= 0) & (self._origin[slots] == s)
        if not kept.any():
            return f[None, :].copy()
        e = self._error[slots[kept]][:, :width]
        # Never the future: only the errors of intervals cleared before t's gate.
        lead = np.arange(width)[None, :]
        e = np.where(np.isfinite(e) & (s[kept][:, None] + lead < t), e, 0.0)
        out = np.repeat(f[None, :], e.shape[0], axis=0)
        out[:, :width] = np.clip(f[None, :width] + e, floor_aud_per_mwh, cap_aud_per_mwh)
        return out


def ensemble_matrix(forecast: np.ndarray, realised: np.ndarray, *, steps_per_day: int,
                    days: int, floor_aud_per_mwh: np.ndarray, cap_aud_per_mwh: np.ndarray
                    ) -> np.ndarray:
    """The ensemble the bidder would plan on at every gate of a span: ``forecast[i]`` the
    horizon published at gate i, ``realised[i]`` interval i's price; returns (n, days, H),
    NaN where fewer than ``days`` scenarios were known (the first days)."""
    n, horizon = forecast.shape
    model = ErrorScenarios(steps_per_day, horizon, days)
    out = np.full((n, days, horizon), np.nan)
    for i in range(n):
        if i > 0:
            model.observe_price(i - 1, float(realised[i - 1]))
        model.observe_forecast(i, forecast[i])
        p = model.paths(i, forecast[i], floor_aud_per_mwh=float(floor_aud_per_mwh[i]),
                        cap_aud_per_mwh=float(cap_aud_per_mwh[i]))
        out[i, :p.shape[0]] = p
    return out
