"""The other players from the real fleet: each generator of the region offers a share of
its registered capacity in price bands set per fuel and technology (config).

The generator list is the 2018/19-era AEMO "Generators and Scheduled Loads" list
(``data/generators_2018.csv``; provenance in ``data/generators_2018.md``). Only
generators (not loads, not batteries) with a registered capacity are used; a unit no
rule matches is left out and reported, so nothing is silently mispriced. Simplifications,
stated: the offers are the same every interval (wind and solar at their average
availability), interconnectors are not modelled, and AEMO's real bids replace the bands
nowhere in the June-October 2018 span (the bid tables at hand cover two units in April
and May 2018 only).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from foundation.config import FleetConfig, FleetRule

__all__ = ["FleetError", "FleetStack", "fleet_stack", "shipped_fleet_path"]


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
    with resources.as_file(resources.files("market_emulator") / "data" /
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
