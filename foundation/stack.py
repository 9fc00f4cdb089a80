"""The other players' stack: market maths the market and the bidder share.

The market clears the battery's bid against the other players' offers; a bidder that
knows (or learns) the shape of those offers plans on it. Both read it here, so the bidder
needs nothing of the emulator:

- :func:`other_offers`: the stack a scenario config names (prices $/MWh, MW): the
  ``fixed`` offers, or the region's real ``fleet`` (also the shape of ``history``);
- :func:`fleet_stack`: the other players from the real fleet. Each generator of the
  region offers a share of its registered capacity in price bands set per fuel and
  technology (config). The generator list is the 2018/19-era AEMO "Generators and
  Scheduled Loads" list (``data/generators_2018.csv``; provenance in
  ``data/generators_2018.md``). Only generators (not loads, not batteries) with a
  registered capacity are used; a unit no rule matches is left out and reported, so
  nothing is silently mispriced. Simplifications, stated: the offers are the same every
  interval (wind and solar at their average availability), interconnectors are not
  modelled, and AEMO's real bids replace the bands nowhere in the June-October 2018 span
  (the bid tables at hand cover two units in April and May 2018 only);
- :func:`sorted_shape` and :func:`anchor`: the history-anchored market
  (``market.other_players: history``), real prices and a battery that moves them.

The history-anchored market. Without the battery, every interval clears at AEMO's real
price (RRP) of the region. The battery's MW move the price along a residual supply curve
through that point: the merit order of the region's real fleet, entered where the fleet's
own price is nearest the real one, and shifted up or down by what is left so that it
passes through the real price exactly:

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
controller that knows the market's shape (``mpc_dp_known`` there) anchors the same shape on
its forecast price.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from foundation.config import FleetConfig, FleetRule, ScenarioConfig

__all__ = ["FleetError", "FleetStack", "anchor", "fleet_stack", "other_offers",
           "shipped_fleet_path", "sorted_shape"]


class FleetError(ValueError):
    """A generator list that cannot be used (the text says why)."""


@dataclass
class FleetStack:
    region: str
    offer_price_aud_per_mwh: np.ndarray
    offer_mw: np.ndarray
    matched_mw: dict[str, float] = field(default_factory=dict)
    """Registered MW per rule (its fuel / technology)."""
    unmatched: list[tuple[str, str, str, float]] = field(default_factory=list)
    """(DUID, fuel, technology, MW) of units no rule matched."""
    rows_rejected: list[tuple[int, str]] = field(default_factory=list)


def shipped_fleet_path() -> Path:
    with resources.as_file(resources.files("foundation") / "data" /
                           "generators_2018.csv") as p:
        return Path(p)


def _rule(rules: tuple[FleetRule, ...], fuel: str, tech: str) -> FleetRule | None:
    f, t = fuel.strip().lower(), tech.strip().lower()
    for r in rules:
        if r.fuel.lower() in f and (not r.technology or r.technology.lower() in t):
            return r
    return None


def fleet_stack(cfg: FleetConfig, region: str) -> FleetStack:
    path = Path(cfg.file) if cfg.file else shipped_fleet_path()
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise FleetError(f"{path}: cannot read the generator list ({exc})") from exc
    reader = csv.DictReader(text.splitlines())
    need = {"Region", "Dispatch Type", "Fuel Source - Descriptor",
            "Technology Type - Descriptor", "DUID", "Reg Cap (MW)"}
    if not need <= set(reader.fieldnames or ()):
        raise FleetError(f"{path}: missing columns {sorted(need - set(reader.fieldnames or ()))}")
    out = FleetStack(region, np.zeros(0), np.zeros(0))
    prices: list[float] = []
    mws: list[float] = []
    for line, row in enumerate(reader, start=2):
        if row["Region"].strip() != region or row["Dispatch Type"].strip() != "Generator":
            continue
        fuel, tech = row["Fuel Source - Descriptor"], row["Technology Type - Descriptor"]
        if "battery" in tech.lower() or "battery" in fuel.lower():
            continue  # storage: the battery's peers are not modelled as generators
        try:
            cap = float(row["Reg Cap (MW)"])
        except ValueError:
            out.rows_rejected.append((line, f"Reg Cap (MW) {row['Reg Cap (MW)']!r} is not a number"))
            continue
        if cap <= 0:
            continue
        rule = _rule(cfg.rules, fuel, tech)
        if rule is None:
            out.unmatched.append((row["DUID"], fuel.strip(), tech.strip(), cap))
            continue
        key = f"{rule.fuel}/{rule.technology}" if rule.technology else rule.fuel
        out.matched_mw[key] = out.matched_mw.get(key, 0.0) + cap
        for share, price in rule.bands:
            prices.append(price)
            mws.append(cap * rule.availability * share)
    if not mws:
        raise FleetError(f"{path}: no generator of {region} matches a fleet rule")
    out.offer_price_aud_per_mwh = np.asarray(prices)
    out.offer_mw = np.asarray(mws)
    return out


def other_offers(config: ScenarioConfig) -> tuple[np.ndarray, np.ndarray]:
    """The other players' stack (prices $/MWh, MW): the fixed offers, or the region's
    fleet (:func:`fleet_stack`; in the history-anchored market, the fleet is its shape)."""
    m = config.market
    if m.other_players in ("fleet", "history"):
        stack = fleet_stack(m.fleet, config.data.region)  # type: ignore[arg-type]
        return stack.offer_price_aud_per_mwh, stack.offer_mw
    return (np.array([o.price_aud_per_mwh for o in m.offers], dtype=float),
            np.array([o.power_mw for o in m.offers], dtype=float))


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
