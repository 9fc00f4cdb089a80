"""The feed in one process (``pricemaker replay``): a controller on AEMO's archived
reports, settled in shadow, without the network.

The same market as ``pricemaker feed`` with a bidder over Zenoh: the reports are read by
the same function (:func:`~market_emulator.feed.intervals_of_file`), ordered by the same
sequencer, and each interval is opened and settled by the same
:class:`~market_emulator.shadow.ShadowMarket`; the bidder is the bidder service's core
(:class:`~bidder.agent.BidderCore`). So its ``intervals.csv`` is the feed run's, row for
row, and a controller can be tried on the real reports in seconds
(``tests/services/test_feed_controllers.py`` checks both for every controller the feed
offers).

A controller that learns a policy learns here in process, as ``simulate`` does; over the
network its trainer does.
"""

from __future__ import annotations

import csv
import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bidder.agent import BidderCore
from bidder.controller import Outcome
from bidder.registry import FEED_CONTROLLERS, SPECS, make_controller
from bidder.shield import Shield
from foundation.config import ScenarioConfig
from market_emulator.feed import FeedInterval, IntervalSequencer, intervals_of_file
from market_emulator.nemweb import DirectorySource
from market_emulator.predispatch import FORECAST_PREFIX, PredispatchBook, PredispatchForecaster
from market_emulator.shadow import COLUMNS, ShadowMarket, record_figures

__all__ = ["FEED_CONTROLLERS", "FeedControllerError", "ReplayResult",
           "check_feed_controller", "replay"]

log = logging.getLogger(__name__)

class FeedControllerError(ValueError):
    """A controller the feed cannot run (the text says why)."""


def check_feed_controller(name: str) -> None:
    """:class:`FeedControllerError` for a controller the feed does not offer."""
    if name not in SPECS:
        raise FeedControllerError(f"unknown controller {name!r}")
    if SPECS[name].knows_offers:
        raise FeedControllerError(
            f"{name} is given the other players' offers, which a real market does not "
            f"publish at bid time; on the feed use one of {', '.join(FEED_CONTROLLERS)}")


@dataclass
class ReplayResult:
    rows: list[dict[str, object]]
    """The ``intervals.csv`` rows (:data:`market_emulator.shadow.COLUMNS`)."""
    revenue_aud: float
    observed_only: int = 0
    gaps: int = 0
    rejected: Counter = field(default_factory=Counter)
    summary: dict[str, object] = field(default_factory=dict)
    """``summary.json``: the feed's figures of the same name."""


def replay(config: ScenarioConfig, source: Path, controller: str, *,
           region: str | None = None, max_intervals: int | None = None,
           out: Path | None = None,
           on_interval: Callable[[dict, float, str], None] | None = None,
           forecast_source: Path | None = None) -> ReplayResult:
    """``controller`` on every interval of the reports in ``source`` (a directory), as the
    feed adapter and a bidder service run it; ``intervals.csv`` into ``out`` when given.
    ``feed.forecast: predispatch`` reads the PUBLIC_PREDISPATCHIS reports in
    ``forecast_source`` (default: ``source``)."""
    check_feed_controller(controller)
    region = region or config.data.region
    res_min = config.data.resolution_min
    market = ShadowMarket(config, market_id=config.services.market_id,
                          agent_id=config.services.agent_id, epoch="replay")
    core = BidderCore(make_controller(controller, config),
                      Shield(config.battery, config.energy_hours), market.agent_id)
    seq = IntervalSequencer(res_min, max_fill_intervals=config.feed.max_fill_intervals)
    ready: list[FeedInterval] = []
    result = ReplayResult([], 0.0)
    book = None
    exclude: tuple[str, ...] = ()
    if config.feed.forecast == "predispatch":
        book = PredispatchBook(region, limits=market.limits)
        for name, data in DirectorySource(Path(forecast_source or source),
                                          prefix=FORECAST_PREFIX).poll():
            book.add_file(name, data)
        exclude = (FORECAST_PREFIX,)
    for name, data in DirectorySource(Path(source), exclude=exclude).poll():
        got = intervals_of_file(name, data, region, res_min, market.limits,
                                demand_of_price=market.demand)
        result.rejected.update(kind for kind, _ in got.rejected)
        seq.push(got.items)
        ready += seq.pop()
    ready += seq.pop()
    if not ready:
        return result
    first_end = ready[0].interval_end
    fc = market.forecaster(first_end, book)
    fc.observe(0, ready[0].price_aud_per_mwh, ready[0].demand_mw)  # observed only
    result.observed_only = 1
    t, k = 1, 1
    while k < len(ready) and (max_intervals is None or len(result.rows) < max_intervals):
        end = first_end + t * market.step
        st, tel = market.open(t, end, fc)
        bid = core.act(st, tel, sequence=t)
        it = ready[k]
        if it.interval_end > end:  # a gap: no price, nothing settles (as the feed's)
            core.observe(Outcome(t, 0.0, 0.0, None))
            result.gaps += 1
            t = round((it.interval_end - first_end) / market.step)
            continue
        done = market.settle(st, tel, bid, it, t)
        if done.warning:
            log.warning("interval %d: %s", t, done.warning)
        if on_interval is not None:
            on_interval(done.row, market.revenue_aud, done.warning)
        other = done.other
        core.observe(Outcome(t, done.result.revenue_aud, done.result.dispatched_power_mw,
                             None if other is None else
                             (other.dispatched_power_mw, other.revenue_aud)))
        fc.observe(t, it.price_aud_per_mwh, it.demand_mw)
        result.rows.append(done.row)
        t, k = t + 1, k + 1
    core.finish()
    result.revenue_aud = market.revenue_aud
    n = len(result.rows)
    days = n * market.hours / 24.0
    result.summary = {
        "source": f"AEMO reports in {source} (replayed in one process)",
        "region": region, "resolution_min": res_min, "controller": controller,
        "accounting": "SHADOW settlement, as the feed's: each bid settled as a price-taker "
                      "at the published RRP by the market's load rule; revenue = settlement "
                      "price x dispatched MW x interval hours",
        "load_rule": config.market.battery_load_rule,
        "impact_aud_per_mwh_per_mw": config.feed.impact_aud_per_mwh_per_mw,
        "intervals": n, "observed_only_intervals": result.observed_only, "gaps": result.gaps,
        "shadow_revenue_aud": result.revenue_aud,
        "shadow_revenue_per_day_aud": result.revenue_aud / days if days else 0.0,
        "shadow_cleared_share": (sum(r["shadow_dispatched_power_mw"] != 0.0
                                     for r in result.rows) / n if n else 0.0),
        "uncleared": market.uncleared(), "rows_rejected": dict(result.rejected),
        "demand": config.feed.demand,
        "forecast_reports": (fc.figures() if isinstance(fc, PredispatchForecaster) else None),
        **record_figures(result.rows, market),
        **core.summary()}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        with (out / "intervals.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            w.writerows(result.rows)
    return result
