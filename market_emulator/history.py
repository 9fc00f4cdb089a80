"""The history-anchored market (``market.other_players: history``): real prices, and a
battery that moves them.

Without the battery, every interval clears at AEMO's real price (RRP) of the region. The
battery's MW move the price along a residual supply curve through that point: the merit
order of the region's real fleet (``market.fleet``, :mod:`market_emulator.fleet`), entered
where the fleet's own price is nearest the real one, and shifted up or down by what is
left so that it passes through the real price exactly:

    j_t   = the fleet's price step nearest RRP_t (ties: the cheaper)
    x*_t  = the middle of that step (MW the others serve without the battery)
    d_t   = RRP_t - price of step j_t (the shift)
    P_t(x) = P_fleet(x) + d_t, within the floor and the cap in force

so P_t(x*_t) = RRP_t: the no-battery clearing price is the real one in every interval
(tested), and selling q MW (or buying) clears at P_t(x*_t - q) (or x*_t + q). Why this
curve: it is the fleet's own shape at the price level the real market was at (steep where
the fleet's steps are: gas peakers and the $1,000-5,000 bands near the top, flat on coal),
it needs no data beyond the RRP and the fleet, and it is exactly the RRP when the battery
does nothing. What it is not: the real bids of the day (no such data for this span), and
above the fleet's top price (RRP beyond $5,000) the shift carries the fleet's top steps
up to the real price unchanged.

:func:`anchor` is the one definition: the emulator builds its stacks with it, and a
controller that knows the market's shape (``mpc_dp_known`` here) anchors the same shape on
its forecast price.
"""

from __future__ import annotations

import numpy as np

__all__ = ["anchor", "sorted_shape"]


def sorted_shape(offer_price: np.ndarray, offer_mw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The shape's steps in merit order: (price of each step, its cumulative MW), offers
    of one price merged into one step."""
    price = np.asarray(offer_price, float)
    mw = np.asarray(offer_mw, float)
    keep = mw > 0
    order = np.argsort(price[keep], kind="stable")
    p, m = price[keep][order], mw[keep][order]
    levels, start = np.unique(p, return_index=True)
    cum = np.cumsum(m)
    ends = np.append(start[1:], p.size) - 1
    return levels, cum[ends]


def anchor(step_price: np.ndarray, step_cum_mw: np.ndarray,
           price: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Where a price sits on the shape: ``(x*, shift)``, the MW the others serve (the
    middle of the step whose price is nearest, ties to the cheaper) and the shift that
    makes the shape pass through ``price`` there. Vectorised over ``price``."""
    p = np.asarray(price, float)
    hi = np.clip(np.searchsorted(step_price, p, side="left"), 0, step_price.size - 1)
    lo = np.clip(hi - 1, 0, step_price.size - 1)
    nearest = np.where(np.abs(step_price[lo] - p) <= np.abs(step_price[hi] - p), lo, hi)
    start = np.where(nearest > 0, step_cum_mw[np.maximum(nearest - 1, 0)], 0.0)
    x_star = 0.5 * (start + step_cum_mw[nearest])
    return x_star, p - step_price[nearest]
