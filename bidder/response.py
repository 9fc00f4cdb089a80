"""Models of the market's price response: what the uniform price is when the battery
trades q MW in an interval of demand D.

In a uniform-price market the other players' offers form a merit order: a step function
P(x) of the MW x they serve. The battery selling q MW (or buying -q) leaves them
x = D - q to serve (a charge under the paper's rule is added to the demand), so the
clearing price is P(D - q): one curve, in the battery's MW *and* the demand. Both
models give P(x), vectorised; the planner (:mod:`bidder.planner`) turns it into the
revenue q P(D - q) h of every candidate dispatch.

- :class:`KnownStack`: the other players' offers themselves (the emulator's, known
  exactly): an upper-bound baseline, perfect knowledge of the market.
- :class:`LearnedStack`: learned online from what a bidder can see, never the offers: each
  interval's public forecast (the no-battery price at the forecast demand, when the
  market publishes that forecast) and, after clearing, the price with the battery's own
  dispatch (read from its state of energy): a point (x = D - q, price). The curve is the
  monotone (isotonic) least-squares fit of those points, so a merit order's steps are
  recovered exactly where points fall on both sides of them. Between two observed
  points it answers *cautiously*: selling (x below the demand) it takes the lower
  neighbour's price, buying the upper one's, so a plan never counts on a step it has not
  seen; beyond the observed range it extends the outermost fitted price (optimism there
  is how the range grows). Intervals where the battery was only partly dispatched are
  not used: the battery set that price itself.

Where the other players' offers move with the price level from one interval to the next
(the history-anchored market, ``mpc.response: anchored``), one curve in MW does not hold;
the price is then modelled around each interval's forecast:

- :class:`AnchoredStack`: the market's merit-order shape anchored on the interval's
  forecast price (:func:`foundation.stack.anchor`): the market's own clearing when
  the forecast is perfect (tested), an upper bound of what knowing the shape gives.
- :class:`LearnedImpact`: the price change the battery's own MW cause, learned online per
  band of the forecast price, added to the forecast.

Where a plan's best dispatch lies: within one step the price is constant, so revenue
q P(D - q) is linear in q there, and the best sale of a step is its largest (the
smallest x still priced at that step), the best purchase of a step its largest too (the
largest x still at that step's price). :meth:`ResponseModel.breakpoints` gives both
families of x, and the planner tries each as an exact first step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.optimize import isotonic_regression

from foundation.stack import anchor, sorted_shape

__all__ = ["AnchoredStack", "KnownStack", "LearnedImpact", "LearnedStack", "ResponseModel"]

_MW_TOL = 1e-9
"""Relative MW round-off, as in the clearing module."""
_STEP_MW = 1e-4
"""How far above a step's last MW a sale aims to stay on the higher step (a tenth of a
kW: its revenue is nothing, its safety against round-off is all)."""


class ResponseModel(Protocol):
    """P(x): the clearing price when the other players serve x MW."""

    def prices(self, x_mw: np.ndarray, demand_mw: np.ndarray, cap_aud_per_mwh: np.ndarray,
               floor_aud_per_mwh: np.ndarray,
               forecast_price_aud_per_mwh: np.ndarray | None = None) -> np.ndarray:
        """The modelled price at each x (broadcast with ``demand_mw``, the interval's
        demand forecast: x below it is a sale, above it a purchase; and with the
        interval's price forecast, which a model anchored on it needs)."""
        ...

    def breakpoints(self, demand_mw: float | None = None,
                    forecast_price_aud_per_mwh: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """``(sell_x, buy_x)``, ascending: the smallest x priced at each step above the
        lowest (the best sale of that step), and the largest x priced at each step below
        the highest (the best purchase of that step); for the interval whose demand and
        price forecasts are given (a model anchored on them needs them)."""
        ...

    def served_limit_mw(self) -> float:
        """Largest x the others can serve (inf when unknown): a purchase beyond it would
        leave demand unserved."""
        ...


@dataclass
class KnownStack:
    """The other players' offers, known exactly (the market's own clearing rule)."""

    offer_price_aud_per_mwh: np.ndarray
    offer_mw: np.ndarray

    def __post_init__(self) -> None:
        price = np.asarray(self.offer_price_aud_per_mwh, float)
        mw = np.asarray(self.offer_mw, float)
        keep = mw > 0
        order = np.argsort(price[keep], kind="stable")
        self._price = price[keep][order]
        self._cum = np.cumsum(mw[keep][order])

    def prices(self, x_mw, demand_mw, cap_aud_per_mwh, floor_aud_per_mwh,
               forecast_price_aud_per_mwh=None) -> np.ndarray:
        x = np.asarray(x_mw, float)
        # The marginal offer is the first whose cumulative MW reaches x (one exactly used
        # up is marginal: the clearing module's rule).
        i = np.searchsorted(self._cum, x - _MW_TOL * np.maximum(np.abs(x), 1.0), side="left")
        p = np.where(i < self._price.size, self._price[np.minimum(i, self._price.size - 1)],
                     cap_aud_per_mwh)
        return np.where(x <= 0, floor_aud_per_mwh, p)

    def breakpoints(self, demand_mw=None, forecast_price_aud_per_mwh=None
                    ) -> tuple[np.ndarray, np.ndarray]:
        # Serving x = cum[k] uses offer k up exactly: its price (a purchase's best); just
        # above it the next offer is marginal (a sale's best on that step). Tied offers
        # make no step.
        steps = self._cum[:-1][np.diff(self._price) > 0]
        return steps + _STEP_MW, steps.copy()

    def served_limit_mw(self) -> float:
        return float(self._cum[-1]) if self._cum.size else 0.0


@dataclass
class LearnedStack:
    """The merit order learned from (MW served by the others, clearing price) points."""

    max_points: int = 50_000
    """Oldest points are dropped beyond this (a market that drifts forgets)."""
    frozen: bool = False
    """No more learning (held-out evaluation)."""
    _x: list[float] = field(default_factory=list)
    _p: list[float] = field(default_factory=list)
    _fit: tuple[np.ndarray, np.ndarray] | None = None
    _breaks: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def n_points(self) -> int:
        return len(self._x)

    def observe(self, served_by_others_mw: float, price_aud_per_mwh: float) -> None:
        """One point of the curve (ignored when frozen or not finite)."""
        if self.frozen or not (math.isfinite(served_by_others_mw)
                               and math.isfinite(price_aud_per_mwh)):
            return
        self._x.append(float(served_by_others_mw))
        self._p.append(float(price_aud_per_mwh))
        if len(self._x) > self.max_points:
            del self._x[0], self._p[0]
        self._fit = None

    def freeze(self) -> None:
        self.frozen = True

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """The observed points (x MW, price $/MWh), in arrival order."""
        return np.asarray(self._x), np.asarray(self._p)

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """The fit: distinct observed x (ascending) and the monotone price at each."""
        if self._fit is None:
            x = np.asarray(self._x, float)
            p = np.asarray(self._p, float)
            if x.size == 0:
                self._fit = (x, p)
            else:
                order = np.argsort(x, kind="stable")
                xs, ps = x[order], p[order]
                # One weighted point per distinct x (repeats are the same question asked again).
                ux, start, counts = np.unique(xs, return_index=True, return_counts=True)
                sums = np.add.reduceat(ps, start)
                fit = isotonic_regression(sums / counts, weights=counts.astype(float),
                                          increasing=True).x
                self._fit = (ux, fit)
            ux, fit = self._fit
            up = np.flatnonzero(np.diff(fit) > 1e-9)  # a step between ux[i] and ux[i + 1]
            self._breaks = (ux[up + 1], ux[up])
        return self._fit

    def prices(self, x_mw, demand_mw, cap_aud_per_mwh, floor_aud_per_mwh,
               forecast_price_aud_per_mwh=None) -> np.ndarray:
        ux, fit = self.curve()
        x = np.asarray(x_mw, float)
        if ux.size == 0:  # nothing seen: a price-taker's view, the floor (no trade pays)
            return np.broadcast_to(np.asarray(floor_aud_per_mwh, float), x.shape).copy()
        selling = x < np.asarray(demand_mw, float)
        # Lower neighbour (at or below x) for a sale, upper (at or above) for a purchase.
        lo = np.clip(np.searchsorted(ux, x, side="right") - 1, 0, ux.size - 1)
        hi = np.clip(np.searchsorted(ux, x, side="left"), 0, ux.size - 1)
        out = np.where(selling, fit[lo], fit[hi])
        return np.clip(out, floor_aud_per_mwh, cap_aud_per_mwh)

    def breakpoints(self, demand_mw=None, forecast_price_aud_per_mwh=None
                    ) -> tuple[np.ndarray, np.ndarray]:
        self.curve()
        assert self._breaks is not None
        return self._breaks

    def served_limit_mw(self) -> float:
        return math.inf


@dataclass
class AnchoredStack:
    """A known merit-order *shape* anchored, every interval, on the interval's price
    forecast (:func:`foundation.stack.anchor`): how a controller that knows the
    history-anchored market's shape (``mpc_dp_known`` there) sees each interval. With the
    perfect forecast it is the market's own stack."""

    offer_price_aud_per_mwh: np.ndarray
    offer_mw: np.ndarray

    def __post_init__(self) -> None:
        self._levels, self._ends = sorted_shape(self.offer_price_aud_per_mwh, self.offer_mw)

    def _anchor(self, forecast_price):
        return anchor(self._levels, self._ends, forecast_price)

    def prices(self, x_mw, demand_mw, cap_aud_per_mwh, floor_aud_per_mwh,
               forecast_price_aud_per_mwh=None) -> np.ndarray:
        if forecast_price_aud_per_mwh is None:
            raise ValueError("an anchored stack needs the interval's price forecast")
        x = np.asarray(x_mw, float)
        d = np.asarray(demand_mw, float)
        x_star, shift = self._anchor(np.asarray(forecast_price_aud_per_mwh, float))
        served = x_star + (x - d)  # q = d - x sold moves the others down the shape by q
        i = np.searchsorted(self._ends, served - _MW_TOL * np.maximum(np.abs(served), 1.0),
                            side="left")
        p = np.where(i < self._levels.size, self._levels[np.minimum(i, self._levels.size - 1)]
                     + shift, cap_aud_per_mwh)
        p = np.where(served <= 0, floor_aud_per_mwh, p)
        return np.clip(p, floor_aud_per_mwh, cap_aud_per_mwh)

    def breakpoints(self, demand_mw=None, forecast_price_aud_per_mwh=None
                    ) -> tuple[np.ndarray, np.ndarray]:
        if demand_mw is None or forecast_price_aud_per_mwh is None:
            return np.zeros(0), np.zeros(0)
        x_star, _ = self._anchor(np.asarray(forecast_price_aud_per_mwh, float))
        steps = self._ends[:-1]
        x = float(demand_mw) + (steps - float(x_star))  # a step's edge, in the demand's MW
        return x + _STEP_MW, x

    def served_limit_mw(self) -> float:
        return math.inf


@dataclass
class LearnedImpact:
    """The price change the battery's own MW cause, learned online and added to each
    interval's price forecast: for markets whose other players change from interval to
    interval (the history-anchored one), where no fixed curve in MW holds.

    A point is (q dispatched, clearing price - the interval's price forecast), kept per
    band of the forecast price (a merit order is steeper where prices are high); within a
    band the impact is the isotonic fit in -q (selling more never raises the price), so a
    forecast that misses adds noise the fit averages out. Answered like
    :class:`LearnedStack` (cautious between points, the outermost beyond them), with no
    change where the band has no point at all: there it plans as a price-taker on the
    forecast until it has seen itself move the price."""

    band_edges_aud_per_mwh: tuple[float, ...] = (
        *(float(p) for p in range(-50, 160, 10)), 200.0, 300.0, 500.0, 1000.0, 5000.0)
    """Where the forecast price's bands start and end ($/MWh): $10 wide from -$50 to $150,
    where most intervals are and the merit order's steps are close, wider above. Chosen
    on SA1's paper span with a perfect forecast (122,683 AUD/day against 116,462 with
    seven bands, 118,451 with $5 bands, 120,897 with $10 bands up to $300); the other
    regions were not looked at before it was fixed."""
    frozen: bool = False
    _bands: dict = field(default_factory=dict)

    def band(self, price: float) -> int:
        return int(np.searchsorted(self.band_edges_aud_per_mwh, price, side="right"))

    def _model(self, b: int) -> LearnedStack:
        if b not in self._bands:
            self._bands[b] = LearnedStack()
        return self._bands[b]

    @property
    def n_points(self) -> int:
        return sum(m.n_points for m in self._bands.values())

    def observe(self, dispatched_mw: float, clearing_price_aud_per_mwh: float,
                forecast_price_aud_per_mwh: float) -> None:
        if self.frozen or not (math.isfinite(dispatched_mw)
                               and math.isfinite(clearing_price_aud_per_mwh)
                               and math.isfinite(forecast_price_aud_per_mwh)):
            return
        # In the band's model x = -q (so that price rises with x, as in a merit order) and
        # the "price" is the change from the forecast.
        self._model(self.band(forecast_price_aud_per_mwh)).observe(
            -dispatched_mw, clearing_price_aud_per_mwh - forecast_price_aud_per_mwh)

    def freeze(self) -> None:
        self.frozen = True
        for m in self._bands.values():
            m.freeze()

    def prices(self, x_mw, demand_mw, cap_aud_per_mwh, floor_aud_per_mwh,
               forecast_price_aud_per_mwh=None) -> np.ndarray:
        if forecast_price_aud_per_mwh is None:
            raise ValueError("a learned impact needs the interval's price forecast")
        x = np.asarray(x_mw, float)
        f_in = np.asarray(forecast_price_aud_per_mwh, float)
        d = np.broadcast_to(np.asarray(demand_mw, float), np.broadcast_shapes(
            np.shape(x), np.shape(demand_mw), f_in.shape))
        x = np.broadcast_to(x, d.shape)
        f = np.broadcast_to(f_in, d.shape)
        # One forecast a row (the planner's rewards: a row per step, a column per power):
        # a band's rows are asked at once. Otherwise every element is its own row. The
        # same numbers either way, without a mask over every element for every band.
        if d.ndim == 2 and f_in.shape == (d.shape[0], 1):
            xs, ds, fs = x, d, f_in[:, 0]
        else:
            xs, ds, fs = x.reshape(-1, 1), d.reshape(-1, 1), f.reshape(-1)
        bands = np.searchsorted(self.band_edges_aud_per_mwh, fs, side="right")
        change = np.zeros(xs.shape)
        for b in np.unique(bands):
            m = self._bands.get(int(b))
            if m is None or m.n_points == 0:
                continue  # nothing seen at this price level: no impact assumed
            rows = np.flatnonzero(bands == b)
            # x - d = -q: a sale (q > 0) is x' < 0 = the model's "demand".
            dx = xs[rows] - ds[rows]
            change[rows] = m.prices(dx, np.zeros(dx.shape), np.inf, -np.inf)
        change = change.reshape(d.shape)
        return np.clip(f + change, floor_aud_per_mwh, cap_aud_per_mwh)

    def breakpoints(self, demand_mw=None, forecast_price_aud_per_mwh=None
                    ) -> tuple[np.ndarray, np.ndarray]:
        if demand_mw is None or forecast_price_aud_per_mwh is None:
            return np.zeros(0), np.zeros(0)
        m = self._bands.get(self.band(float(forecast_price_aud_per_mwh)))
        if m is None or m.n_points == 0:
            return np.zeros(0), np.zeros(0)
        sell, buy = m.breakpoints()
        return float(demand_mw) + sell, float(demand_mw) + buy

    def served_limit_mw(self) -> float:
        return math.inf
