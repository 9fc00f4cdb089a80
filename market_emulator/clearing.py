"""Uniform-price merit-order clearing. Pure and vectorised: no I/O, no state.

The market of the paper (eqs. 1-3): dispatch the cheapest offers until the demand is
met; every dispatched MW is paid the price of the marginal offer.

Inputs of :func:`merit_order` (leading axes are a batch of independent intervals):

==================  ==========  =====  ==================================================
name                shape       unit   meaning
==================  ==========  =====  ==================================================
offer_price         (..., N)    $/MWh  price of each offer, within [floor, cap]
offer_mw            (..., N)    MW     quantity of each offer, >= 0 (0 = no offer)
demand_mw           (...)       MW     inelastic demand to serve, >= 0
cap_aud_per_mwh     (...)       $/MWh  market price cap in force (the price when short)
floor_aud_per_mwh   (...)       $/MWh  market floor price
==================  ==========  =====  ==================================================

Outputs (:class:`MeritOrder`): ``price_aud_per_mwh`` (...), ``dispatch_mw`` (..., N),
``served_mw`` and ``unserved_mw`` (...).

Rules, all of them:

- offers are taken in price order; an offer with 0 MW takes no part;
- the price is the price of the marginal offer, the one whose quantity completes the
  demand (an offer exactly used up is marginal: the next one is not needed);
- offers tied at the marginal price share the remaining demand pro rata to their MW;
- when demand exceeds all offers, every offer is dispatched, the price is the market
  price cap and the shortfall is reported as ``unserved_mw``;
- with zero demand nothing is dispatched and the price is that of the cheapest offer:
  the cost of the next MW (the cap when there is no offer at all: the next MW cannot be
  served, as for any positive demand).

:func:`clear` adds the battery to one interval: a generation offer joins the stack (it
never replaces an offer, unless ``replace_last_offer`` reproduces the authors' code); a
charging bid is added to the demand (the paper) or is a price-responsive demand bid.
:func:`clear_bands` does the same for a NEM band bid (:class:`gateway.messages.BandBid`):
each generation band one more offer; load bands added to the demand, or each a
price-responsive demand step, dearest first. A single band clears exactly as the pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from foundation.bands import generation_steps, load_steps
from gateway.messages import BandBid

__all__ = [
    "BatteryLoadRule",
    "ClearingInputError",
    "ClearingResult",
    "MeritOrder",
    "clear",
    "clear_bands",
    "merit_order",
]

BatteryLoadRule = Literal["add_to_demand", "demand_bid"]

_REL_TOL = 1e-9
"""Relative tolerance on MW comparisons (float round-off in cumulative sums)."""


class ClearingInputError(ValueError):
    """Offers or demand the market cannot clear (non-finite, negative, out of range)."""


@dataclass(frozen=True)
class MeritOrder:
    """Result of :func:`merit_order`; arrays shaped like the inputs' batch."""

    price_aud_per_mwh: np.ndarray
    dispatch_mw: np.ndarray
    served_mw: np.ndarray
    unserved_mw: np.ndarray


def _check(offer_price: np.ndarray, offer_mw: np.ndarray, demand: np.ndarray,
           cap: np.ndarray, floor: np.ndarray) -> None:
    if not (np.all(np.isfinite(offer_price)) and np.all(np.isfinite(offer_mw))):
        raise ClearingInputError("offer prices and quantities must be finite")
    if np.any(offer_mw < 0):
        raise ClearingInputError(f"offer quantities must be >= 0 MW (min {offer_mw.min()})")
    if not np.all(np.isfinite(demand)) or np.any(demand < 0):
        raise ClearingInputError(f"demand must be finite and >= 0 MW (got {demand.min()})")
    if np.any(floor >= cap):
        raise ClearingInputError("the market floor must be below the price cap")
    active = offer_mw > 0
    if np.any(active & ((offer_price > cap[..., None]) | (offer_price < floor[..., None]))):
        raise ClearingInputError("an offer price lies outside [market floor, price cap]")


def merit_order(
    offer_price: np.ndarray,
    offer_mw: np.ndarray,
    demand_mw: np.ndarray | float,
    cap_aud_per_mwh: np.ndarray | float,
    floor_aud_per_mwh: np.ndarray | float,
) -> MeritOrder:
    """Clear a uniform-price market (see the module docstring for the rules)."""
    price = np.asarray(offer_price, dtype=float)
    mw = np.asarray(offer_mw, dtype=float)
    demand = np.asarray(demand_mw, dtype=float)
    if (price.ndim == 1 and mw.shape == price.shape and demand.ndim == 0
            and np.ndim(cap_aud_per_mwh) == 0 and np.ndim(floor_aud_per_mwh) == 0):
        return _clear_one(price.tolist(), mw.tolist(), float(demand), float(cap_aud_per_mwh),
                          float(floor_aud_per_mwh))
    return _merit_order_batched(price, mw, demand, cap_aud_per_mwh, floor_aud_per_mwh)


def _merit_order_batched(price: np.ndarray, mw: np.ndarray, demand: np.ndarray,
                         cap_aud_per_mwh: np.ndarray | float,
                         floor_aud_per_mwh: np.ndarray | float) -> MeritOrder:
    batch = np.broadcast_shapes(price.shape[:-1], mw.shape[:-1], demand.shape,
                                np.shape(cap_aud_per_mwh), np.shape(floor_aud_per_mwh))
    n = max(price.shape[-1], mw.shape[-1])
    price = np.broadcast_to(price, batch + (n,))
    mw = np.broadcast_to(mw, batch + (n,))
    demand = np.broadcast_to(demand, batch)
    cap = np.broadcast_to(np.asarray(cap_aud_per_mwh, dtype=float), batch)
    floor = np.broadcast_to(np.asarray(floor_aud_per_mwh, dtype=float), batch)
    _check(price, mw, demand, cap, floor)

    active = mw > 0
    q = np.where(active, mw, 0.0)
    key = np.where(active, price, np.inf)
    order = np.argsort(key, axis=-1, kind="stable")
    cum = np.cumsum(np.take_along_axis(q, order, axis=-1), axis=-1)
    total = cum[..., -1]
    tol = _REL_TOL * np.maximum(1.0, demand)
    # Marginal offer: the first whose cumulative supply reaches the demand.
    k = np.minimum(np.sum(cum < (demand - tol)[..., None], axis=-1), n - 1)
    marginal = np.take_along_axis(np.take_along_axis(key, order, axis=-1),
                                  k[..., None], axis=-1)[..., 0]
    short = demand > total + tol
    marginal = np.where(np.isfinite(marginal), marginal, cap)  # no offer at all

    below = np.where(price < marginal[..., None], q, 0.0)
    at = np.where(price == marginal[..., None], q, 0.0)
    at_total = at.sum(axis=-1)
    remaining = demand - below.sum(axis=-1)
    with np.errstate(over="ignore"):  # a subnormal tied total: the share clips to 1 below
        share = np.divide(remaining, at_total, out=np.zeros_like(remaining), where=at_total > 0)
    share = np.clip(share, 0.0, 1.0)
    dispatch = below + at * share[..., None]
    dispatch = np.where(short[..., None], q, dispatch)
    served = dispatch.sum(axis=-1)
    return MeritOrder(
        price_aud_per_mwh=np.where(short, cap, marginal),
        dispatch_mw=dispatch,
        served_mw=served,
        unserved_mw=np.where(short, demand - total, 0.0),
    )


_SCALAR_MAX_OFFERS = 128
"""Up to this many offers one interval is cleared by :func:`_merit_order_scalar`: numpy's
per-call overhead exceeds the work at these sizes; larger stacks use the batched path."""


def _clear_one(price: list[float], mw: list[float], demand: float, cap: float,
               floor: float) -> MeritOrder:
    """One interval: the one place that picks the engine for it."""
    if len(price) <= _SCALAR_MAX_OFFERS:
        return _merit_order_scalar(price, mw, demand, cap, floor)
    return _merit_order_batched(np.array(price), np.array(mw), np.asarray(demand), cap, floor)


def _merit_order_scalar(price: list[float], mw: list[float], demand: float, cap: float,
                        floor: float) -> MeritOrder:
    # One interval, the rules of the module docstring on plain floats. Tests check it
    # against the batched path, and both against nempy.
    for p, q in zip(price, mw, strict=True):
        if not (math.isfinite(p) and math.isfinite(q)):
            raise ClearingInputError("offer prices and quantities must be finite")
        if q < 0:
            raise ClearingInputError(f"offer quantities must be >= 0 MW (got {q})")
        if q > 0 and not floor <= p <= cap:
            raise ClearingInputError("an offer price lies outside [market floor, price cap]")
    if not (math.isfinite(demand) and demand >= 0):
        raise ClearingInputError(f"demand must be finite and >= 0 MW (got {demand})")
    if floor >= cap:
        raise ClearingInputError("the market floor must be below the price cap")
    total = math.fsum(q for q in mw if q > 0)
    tol = _REL_TOL * max(1.0, demand)
    if demand > total + tol:
        return MeritOrder(np.asarray(cap), np.array([max(q, 0.0) for q in mw]),
                          np.asarray(total), np.asarray(demand - total))
    marginal = cap  # no offer at all (and zero demand): the next MW cannot be served
    cum = 0.0
    for i in sorted((i for i, q in enumerate(mw) if q > 0), key=price.__getitem__):
        cum += mw[i]
        if cum >= demand - tol:
            marginal = price[i]
            break
    below = at = 0.0
    for p, q in zip(price, mw, strict=True):
        if q > 0:
            if p < marginal:
                below += q
            elif p == marginal:
                at += q
    share = min(max((demand - below) / at, 0.0), 1.0) if at > 0 else 0.0
    dispatch = [q if p < marginal else q * share if p == marginal else 0.0
                for p, q in ((p, max(q, 0.0)) for p, q in zip(price, mw, strict=True))]
    return MeritOrder(np.asarray(marginal), np.array(dispatch), np.asarray(math.fsum(dispatch)),
                      np.asarray(0.0))


@dataclass(frozen=True)
class ClearingResult:
    """One interval cleared with the battery in it."""

    price_aud_per_mwh: float
    """The uniform clearing price."""
    battery_dispatch_mw: float
    """Battery's dispatched power: + generation, - consumption, 0 when not dispatched."""
    offer_dispatch_mw: np.ndarray
    """Dispatch of each of the other players' offers, in their order."""
    demand_mw: float
    """The native demand (without the battery's load)."""
    unserved_mw: float
    """Demand (native plus any battery load under ``add_to_demand``) left unserved."""


def clear(
    offer_price: np.ndarray,
    offer_mw: np.ndarray,
    demand_mw: float,
    *,
    bid_price_aud_per_mwh: float | None,
    bid_power_mw: float,
    cap_aud_per_mwh: float,
    floor_aud_per_mwh: float,
    load_rule: BatteryLoadRule = "add_to_demand",
    replace_last_offer: bool = False,
) -> ClearingResult:
    """Clear one interval with the battery's bid (``bid_power_mw``: + sells, - buys, 0 none):
    :func:`clear_bands` with one band on the bid's side.

    Generation: the bid is one more offer in the stack, tied pro rata like any other
    (``replace_last_offer`` makes it overwrite the last offer instead: the authors'
    code, for the ``faithful`` accounting only).

    Charging under ``add_to_demand`` (the paper): the MW are added to the demand. When the
    sum exceeds all offers the price is the cap, and the battery's load is curtailed first
    (native demand is firm; the battery's is not), the rest reported unserved.

    Charging under ``demand_bid``: the battery buys up to its MW while the price is at or
    below its bid price; where it is partly served, its bid is marginal and sets the price.
    """
    prices = np.asarray(offer_price, dtype=float).tolist()
    mws = np.asarray(offer_mw, dtype=float).tolist()
    if not math.isfinite(bid_power_mw):
        raise ClearingInputError(f"battery bid power {bid_power_mw} is not finite")
    if bid_power_mw != 0.0:
        if bid_price_aud_per_mwh is None or not math.isfinite(bid_price_aud_per_mwh):
            raise ClearingInputError("a battery bid needs a finite price")
        if not floor_aud_per_mwh <= bid_price_aud_per_mwh <= cap_aud_per_mwh:
            raise ClearingInputError(
                f"battery bid price {bid_price_aud_per_mwh} outside "
                f"[{floor_aud_per_mwh}, {cap_aud_per_mwh}]")
    sell = [(float(bid_price_aud_per_mwh), float(bid_power_mw))] if bid_power_mw > 0.0 else []
    buy = [(float(bid_price_aud_per_mwh), -float(bid_power_mw))] if bid_power_mw < 0.0 else []  # type: ignore[arg-type]
    if replace_last_offer and bid_power_mw > 0.0:
        # The authors' code writes the battery's offer into the last slot of the stack.
        r = _clear_steps(prices[:-1], mws[:-1], demand_mw, sell, [], cap_aud_per_mwh,
                         floor_aud_per_mwh, load_rule)
        return ClearingResult(r.price_aud_per_mwh, r.battery_dispatch_mw,
                              np.concatenate([r.offer_dispatch_mw, [0.0]]), r.demand_mw,
                              r.unserved_mw)
    if replace_last_offer and bid_power_mw < 0.0:
        # ...whenever it bids: a purchase empties the last offer.
        mws = mws[:-1] + [0.0]
    return _clear_steps(prices, mws, demand_mw, sell, buy, cap_aud_per_mwh, floor_aud_per_mwh,
                        load_rule)


def clear_bands(
    offer_price: np.ndarray,
    offer_mw: np.ndarray,
    demand_mw: float,
    *,
    bands: BandBid,
    cap_aud_per_mwh: float,
    floor_aud_per_mwh: float,
    load_rule: BatteryLoadRule = "add_to_demand",
) -> ClearingResult:
    """Clear one interval with the battery's band bid, already checked against the rules
    (:func:`foundation.bands.check_bands`: ten increasing prices per side, within the
    limits, sides that do not cross).

    Generation: each band, its availability capped by the maximum cheapest band first, is
    one more offer in the stack (tied pro rata like any other). Load under
    ``add_to_demand``: the bands' MW (capped by the maximum) are added to the demand, the
    battery's load curtailed first when the market is short, as :func:`clear` does.
    Load under ``demand_bid``: the bands are demand steps taken dearest first; a step is
    bought whole while the price with it stays at or below its price; the first that
    cannot be is marginal: it buys what is offered at or below its price and sets the
    price, and cheaper steps buy nothing."""
    return _clear_steps(np.asarray(offer_price, dtype=float).tolist(),
                        np.asarray(offer_mw, dtype=float).tolist(), demand_mw,
                        generation_steps(bands), load_steps(bands), cap_aud_per_mwh,
                        floor_aud_per_mwh, load_rule)


def _clear_steps(prices: list[float], mws: list[float], demand_mw: float,
                 gen: list[tuple[float, float]], steps: list[tuple[float, float]],
                 cap_aud_per_mwh: float, floor_aud_per_mwh: float,
                 load_rule: BatteryLoadRule) -> ClearingResult:
    """The one clearing of a battery's offer: ``gen`` its generation steps (price, MW),
    cheapest first, each one more offer in the stack; ``steps`` its load steps, dearest
    first (the rules: :func:`clear_bands`). A plain bid is one step on one side."""
    n = len(mws)
    stack_p = prices + [p for p, _ in gen]
    stack_q = mws + [q for _, q in gen]

    def solve(demand: float) -> MeritOrder:
        return _clear_one(stack_p, stack_q, float(demand), float(cap_aud_per_mwh),
                          float(floor_aud_per_mwh))

    def result(price: float, r: MeritOrder, load: float | None,
               unserved: float) -> ClearingResult:
        # (0.0 to start: no generation step sells 0.0 MW, a float)
        sold = sum(r.dispatch_mw[n:].tolist(), 0.0)
        # -load, not 0.0 - load, when nothing is sold: the pair's -0.0 stays -0.0.
        battery = sold if load is None else -load if sold == 0.0 else sold - load
        return ClearingResult(float(price), battery, r.dispatch_mw[:n], float(demand_mw),
                              float(unserved))

    load = sum(q for _, q in steps)
    if load == 0.0:
        r = solve(demand_mw)
        return result(float(r.price_aud_per_mwh), r, None, float(r.unserved_mw))
    if load_rule == "add_to_demand":
        r = solve(demand_mw + load)
        served = load
        if r.unserved_mw > 0:
            supply = math.fsum(q for q in mws if q > 0)
            served = min(max(supply - demand_mw, 0.0), load)
        return result(float(r.price_aud_per_mwh), r, served, float(r.unserved_mw))
    if load_rule != "demand_bid":
        raise ClearingInputError(f"unknown battery load rule {load_rule!r}")
    accepted = 0.0
    current = solve(demand_mw)
    for bid_price, step in steps:
        if step <= 0.0:
            continue
        if current.unserved_mw > 0 or current.price_aud_per_mwh > bid_price:
            break
        full = solve(demand_mw + accepted + step)
        if full.unserved_mw == 0 and full.price_aud_per_mwh <= bid_price:
            accepted += step
            current = full
            continue
        # This step is marginal: it buys what is offered at or below its price.
        cheap = math.fsum(q for p, q in zip(stack_p, stack_q, strict=True)
                          if p <= bid_price and q > 0)
        accepted += min(max(cheap - demand_mw - accepted, 0.0), step)
        part = solve(demand_mw + accepted)
        return result(bid_price, part, accepted, 0.0)
    return result(float(current.price_aud_per_mwh), current, accepted or None,
                  float(current.unserved_mw))
