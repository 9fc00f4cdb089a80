"""The value of stored energy as the bid: an offer curve that lets the realised price
choose the dispatch.

A planner's value of the state of energy after this interval, V1 (the dynamic
program's :attr:`bidder.planner.DPPlan.value_next_aud`), says what each MW is worth: at
a price p, selling (or buying) q MW this interval earns p q h and leaves V1(s after q),
so the best dispatch at p is

    q(p) = argmax over feasible q of [ p q h + V1(soe_after(q)) ]

For each candidate q that is a line in p (slope q h, intercept V1(after q)); q(p) is the
line on top, and the curve is the upper envelope of the lines: a step function of p,
non-decreasing (a higher price never sells less: p q is supermodular, and at a tie the
larger q is taken), whose steps sit at the prices where the next line overtakes. Offered
as it is, the market clears it against the other players wherever the price falls: when
the forecast misses, the realised price still dispatches the battery where its energy is
worth it, which a single pair priced at the forecast cannot.

What this curve is: the price-taker's best response to each price, with V1 from a plan
that knows the battery's impact on the later intervals of the horizon (the exact MPC's).
What it is not: the supply function of a price-maker that shapes its curve to the
residual supply it faces this interval (Klemperer and Meyer); the market clears this
curve in its stack, so this interval's impact is the market's, not chosen.

:func:`value_curve` builds the envelope, :func:`curve_bands` writes it as a
:class:`gateway.messages.BandBid` of ``kind="curve"`` (:mod:`foundation.bands`'s rules
for a curve), at most ``MAX_CURVE_STEPS`` steps a side: more are merged, each merged
step at its dearest price for a sale and its cheapest for a purchase (it then moves
energy only where every part of it would have). :func:`supply_curve` is the price-maker's
form. :func:`day_ladder` and :func:`nem_bands` put either into the NEM's bid: ten band
prices a side fixed for the trading day, availabilities rebid every interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from foundation.bands import MAX_CURVE_STEPS, N_BANDS
from gateway.messages import BandBid

__all__ = ["LEVELS_AUD_PER_MWH", "SPIKE_LEVELS_AUD_PER_MWH", "TICK_AUD_PER_MWH", "ValueCurve",
           "limit_purchases",
           "curve_bands", "day_ladder", "nem_bands", "supply_curve", "value_curve"]

SPIKE_LEVELS_AUD_PER_MWH = (300.0, 1000.0, 5000.0)
"""Three of a NEM band bid's ten prices stand at these spike levels (the rest where the
day's prices and the energy's value fall): :func:`day_ladder`."""

LEVELS_AUD_PER_MWH = np.unique(np.concatenate([
    [-1000.0, -500.0, -300.0, -200.0, -150.0, -100.0, -75.0, -50.0, -40.0, -30.0, -20.0,
     -10.0, -5.0], np.arange(0.0, 300.0, 5.0), np.geomspace(300.0, 15_000.0, 30)]))
"""The price levels a supply curve is built over (with the forecast's own): every $5 of
the ordinary range, and the spikes geometrically up to the highest cap. The same for
every region, battery and span: nothing is chosen per scenario."""

TICK_AUD_PER_MWH = 0.01
"""A sale step that would stand at the very price of a purchase step (a jump from buying
to selling) is priced this much above it: the sides of a bid may not cross."""


@dataclass(frozen=True)
class ValueCurve:
    """q(p), the best dispatch at each price: ``power_mw[0]`` below ``price_aud_per_mwh[0]``,
    ``power_mw[k]`` from ``price_aud_per_mwh[k - 1]`` on (MW, + discharge)."""

    power_mw: np.ndarray
    """The dispatches on the envelope, strictly increasing."""
    price_aud_per_mwh: np.ndarray
    """Where each next dispatch takes over, strictly increasing (one fewer)."""

    def at(self, price_aud_per_mwh: float) -> float:
        """q(p): the dispatch the curve offers at a price (the larger at a step's price)."""
        return float(self.power_mw[int(np.searchsorted(self.price_aud_per_mwh,
                                                       price_aud_per_mwh, side="right"))])


def value_curve(power_mw: np.ndarray, value_after_aud: np.ndarray,
                interval_hours: float) -> ValueCurve:
    """The upper envelope of p -> p q h + v over the candidates (``power_mw``, each with
    ``value_after_aud``: V1 of the state it leads to; -inf or NaN: infeasible, left out)."""
    q = np.asarray(power_mw, float)
    v = np.asarray(value_after_aud, float)
    keep = np.isfinite(q) & np.isfinite(v)
    if not keep.any():
        raise ValueError("no feasible dispatch to build a curve from")
    q, v = q[keep], v[keep]
    order = np.lexsort((v, q))  # by q, then by value: the last of each q is its best
    q, v = q[order], v[order]
    last = np.append(q[1:] != q[:-1], True)
    q, v = q[last], v[last]
    a = q * interval_hours
    hull: list[int] = []
    cross: list[float] = []
    for j in range(q.size):
        while hull:
            i = hull[-1]
            x = (v[i] - v[j]) / (a[j] - a[i])  # where line j overtakes line i
            if cross and x <= cross[-1]:
                hull.pop()  # i is never alone on top (at a tie the larger q wins)
                cross.pop()
                continue
            cross.append(float(x))
            break
        hull.append(j)
    return ValueCurve(q[hull], np.asarray(cross, float))


def limit_purchases(curve: ValueCurve, limit_aud_per_mwh: float) -> ValueCurve:
    """The curve buying nothing at a price above ``limit_aud_per_mwh``: below it
    unchanged; from it on max(q(p), 0), still non-decreasing in price (as bands, its last
    purchase step is at the limit: bought while the price is at or below it)."""
    limit = float(limit_aud_per_mwh)
    prices, power = curve.price_aud_per_mwh, curve.power_mw
    k = int(np.searchsorted(prices, limit, side="left"))  # breakpoints below the limit
    if power[k] >= 0.0:  # it buys nothing at the limit already (nor above: monotone)
        return curve
    above = [(float(x), float(q)) for x, q in zip(prices[k:], power[k + 1:], strict=True)
             if q > 0.0]
    if not above or above[0][0] > limit:
        above = [(limit, 0.0), *above]  # from the limit on: idle until a sale takes over
    return ValueCurve(np.array([*power[:k + 1], *(q for _, q in above)]),
                      np.array([*prices[:k], *(x for x, _ in above)]))


def supply_curve(power_mw: np.ndarray, price_aud_per_mwh: np.ndarray,
                 anchor: int) -> ValueCurve:
    """A price-maker's supply function through its best point at each price level
    (:meth:`bidder.planner.DPPlanner.scenario_points`, given in the levels' order; point
    ``anchor`` is the forecast's own, the plan's first step): the dispatch of each point
    offered from its own price on, a tick below it for a sale (a tick above for a
    purchase), as the pair's ``step`` pricing does: the point's price is an offer of the
    others', and an offer tied with it would be shared pro rata.

    The market takes monotone offers only, and the points need not be (a lower level with
    less MW can clear dearer): the forecast's point is kept, and from it outwards, a point
    is kept only when it sells less at a lower price (below) or more at a higher price
    (above) than the last one kept."""
    q = np.asarray(power_mw, float)
    p = np.asarray(price_aud_per_mwh, float)
    p = np.where(q > 0, p - TICK_AUD_PER_MWH, np.where(q < 0, p + TICK_AUD_PER_MWH, p))
    below: list[tuple[float, float]] = []
    for i in range(anchor - 1, -1, -1):
        last_q, last_p = below[-1] if below else (q[anchor], p[anchor])
        if q[i] < last_q and p[i] < last_p:
            below.append((float(q[i]), float(p[i])))
    above: list[tuple[float, float]] = [(float(q[anchor]), float(p[anchor]))]
    for i in range(anchor + 1, q.size):
        if q[i] > above[-1][0] and p[i] > above[-1][1]:
            above.append((float(q[i]), float(p[i])))
    points = below[::-1] + above
    return ValueCurve(np.array([x for x, _ in points]), np.array([y for _, y in points[1:]]))


def _merge(prices: list[float], mws: list[float], dearest: bool
           ) -> tuple[list[float], list[float]]:
    """Strictly increasing prices (a step not above the one before joins it) and at most
    MAX_CURVE_STEPS steps (consecutive ones merged); a merged step stands at its dearest
    price (``dearest``: a sale) or its cheapest (a purchase)."""
    p: list[float] = []
    m: list[float] = []
    for price, mw in zip(prices, mws, strict=True):
        if p and price <= p[-1]:
            m[-1] += mw
            if dearest:
                p[-1] = max(p[-1], price)
            continue
        p.append(price)
        m.append(mw)
    prices, mws = p, m
    n = len(prices)
    if n <= MAX_CURVE_STEPS:
        return prices, mws
    groups = np.array_split(np.arange(n), MAX_CURVE_STEPS)
    return ([prices[g[-1]] if dearest else prices[g[0]] for g in groups],
            [float(sum(mws[i] for i in g)) for g in groups])


def curve_bands(curve: ValueCurve, trading_day: str, *, floor_aud_per_mwh: float,
                cap_aud_per_mwh: float) -> BandBid:
    """The curve as the market takes it, on [floor, cap): a generation step at each price
    where the dispatch rises above 0 MW (its MW the rise), a load step at each price where
    the purchase falls (bought while the price is at or below it)."""
    floor, cap = float(floor_aud_per_mwh), float(cap_aud_per_mwh)
    inside = (curve.price_aud_per_mwh > floor) & (curve.price_aud_per_mwh < cap)
    first = int(np.searchsorted(curve.price_aud_per_mwh, floor, side="right"))
    q_floor = float(curve.power_mw[first])  # the dispatch at the floor
    steps = [(float(x), float(curve.power_mw[k + 1]))
             for k, x in enumerate(curve.price_aud_per_mwh) if inside[k]]
    gen_p: list[float] = []
    gen_q: list[float] = []
    load_p: list[float] = []
    load_q: list[float] = []
    if q_floor > 0:
        gen_p.append(floor)
        gen_q.append(q_floor)
    before = q_floor
    for price, after in steps:
        if before < 0:  # the purchase falls from -before to max(-after, 0) here
            load_p.append(price)
            load_q.append(-before - max(-after, 0.0))
        if after > 0:
            sale = (min(price + TICK_AUD_PER_MWH, cap) if load_p and load_p[-1] == price
                    else price)
            gen_p.append(sale)
            gen_q.append(after - max(before, 0.0))
        before = after
    if before < 0:  # still buying just below the cap: buy at any price
        load_p.append(cap)
        load_q.append(-before)
    gen_p, gen_q = _merge(gen_p, gen_q, dearest=True)
    load_p, load_q = _merge(load_p, load_q, dearest=False)
    if not gen_p:
        gen_p, gen_q = [cap], [0.0]
    if not load_p:
        load_p, load_q = [floor], [0.0]
    return BandBid(trading_day=trading_day, kind="curve",
                   generation_price_aud_per_mwh=tuple(gen_p), generation_mw=tuple(gen_q),
                   max_generation_mw=float(sum(gen_q)),
                   load_price_aud_per_mwh=tuple(load_p), load_mw=tuple(load_q),
                   max_load_mw=float(sum(load_q)))


def day_ladder(forecast_aud_per_mwh: np.ndarray, curve: ValueCurve, *,
               floor_aud_per_mwh: float, cap_aud_per_mwh: float) -> tuple[float, ...]:
    """A trading day's ten band prices (the NEM fixes them for the day; both sides take
    them): seven where the day's forecast prices and the curve's own steps fall (their
    quantiles 1/14, 3/14 .. 13/14), and the spike levels; in cents, strictly increasing,
    within [floor, cap). One rule for every region, battery and span."""
    floor, cap = float(floor_aud_per_mwh), float(cap_aud_per_mwh)
    steps = curve.price_aud_per_mwh[(curve.price_aud_per_mwh > floor)
                                    & (curve.price_aud_per_mwh < cap)]
    seen = np.concatenate([np.asarray(forecast_aud_per_mwh, float), steps])
    seen = seen[(seen > floor) & (seen < cap)]
    ordinary = (np.quantile(seen, (np.arange(7) * 2 + 1) / 14) if seen.size
                else np.linspace(0.0, 300.0, 9)[1:8])
    ladder = sorted({round(float(x), 2) for x in (*ordinary, *SPIKE_LEVELS_AUD_PER_MWH)
                     if floor < x < cap})
    # Ten strictly increasing prices: fill between the widest gaps, then trim the top.
    while len(ladder) < N_BANDS:
        lo = [floor + 0.01, *ladder]
        hi = [*ladder, cap - 0.01]
        gaps = [b - a for a, b in zip(lo, hi, strict=True)]
        i = int(np.argmax(gaps))
        ladder.insert(i, round((lo[i] + hi[i]) / 2, 2))
        ladder = sorted(set(ladder))
    return tuple(ladder[:N_BANDS])


def nem_bands(curve: ValueCurve, prices: tuple[float, ...], trading_day: str, *,
              soe_mwh: float) -> BandBid:
    """The curve in the day's ten bands, a NEM bid: each generation band sells the rise of
    the curve's sale at its price (so at any price the bid sells what the curve sells at
    the dearest band price not above it: never more), each load band buys the fall of
    its purchase (what the curve buys at the cheapest band price not below it). Its
    availabilities follow the curve every interval: a rebid, with its reason."""
    at = [curve.at(p) for p in prices]
    sell = [max(q, 0.0) for q in at]
    buy = [max(-q, 0.0) for q in at]
    gen = [sell[0]] + [max(sell[i] - sell[i - 1], 0.0) for i in range(1, len(prices))]
    load = [max(buy[i] - buy[i + 1], 0.0) for i in range(len(prices) - 1)] + [buy[-1]]
    return BandBid(trading_day=trading_day, kind="nem",
                   generation_price_aud_per_mwh=prices, generation_mw=tuple(gen),
                   max_generation_mw=float(sum(gen)),
                   load_price_aud_per_mwh=prices, load_mw=tuple(load),
                   max_load_mw=float(sum(load)),
                   rebid_reason=f"the value of stored energy at {soe_mwh:.1f} MWh")
