"""The in-process run: market and plant (the environment), a controller and the shield.

This is the same loop the services run across processes, in one process: each interval
the controller sees the market state and the plant's telemetry, the shield checks its
bid, the market clears it and the plant follows the dispatch.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from bidder.agent import BidderCore
from bidder.controller import Controller, Outcome
from bidder.registry import SPECS, describe, make_controller
from bidder.shield import Shield
from foundation.config import ScenarioConfig
from foundation.feasibility import check_bid
from foundation.records import IntervalRecord, interval_record, summarize, write_records
from market_emulator.env import MarketEnv
from market_emulator.scenario import Scenario, build_scenario

__all__ = ["SimulationResult", "controller_for", "run_simulation", "simulate", "write_outputs"]

log = logging.getLogger(__name__)

def controller_for(name: str, scenario: Scenario, *, record: bool = False) -> Controller:
    """The controller ``name`` for a built scenario (a known-stack controller is given the
    scenario's own stack)."""
    return make_controller(name, scenario.config, record=record,
                           stack=(scenario.offer_price_aud_per_mwh, scenario.offer_mw))


@dataclass
class SimulationResult:
    scenario: Scenario
    controller: Controller | None
    """None for a run read back from the emulator service."""
    records: list[IntervalRecord]
    summary: dict[str, object]


def run_simulation(
    scenario: Scenario,
    controller: Controller,
    *,
    progress: Callable[[Iterable[int]], Iterable[int]] | None = None,
) -> SimulationResult:
    """Run every interval of ``scenario`` with ``controller``; nothing is written."""
    cfg = scenario.config
    env = MarketEnv(scenario, market_id=cfg.services.market_id, agent_id=cfg.services.agent_id)
    env.reset(seed=cfg.seed)
    shield = Shield(cfg.battery, scenario.energy_hours)
    core = BidderCore(controller, shield, env.agent_id)
    # The market's own check of the applied bid, independent of the bidder's shield: a
    # shield bug cannot hide here.
    records: list[IntervalRecord] = []
    started = time.perf_counter()
    steps: Iterable[int] = range(scenario.n_intervals)
    for _ in (progress(steps) if progress else steps):
        state = env.market_state()
        telemetry = env.telemetry()
        bid = core.act(state, telemetry)
        offer = None if bid.abstain else bid
        after = check_bid(cfg.battery, scenario.energy_hours, offer, state, telemetry)
        shadow = env.shadow(bid)  # a learner's counterfactual bid, cleared alone
        outcome = env.step_bid(offer)
        records.append(interval_record(outcome, bid, violation_after_shield=after.any))
        core.observe(Outcome(outcome.interval_id, outcome.revenue_aud,
                             outcome.clearing.battery_dispatch_mw, shadow))
    core.finish()
    wall = time.perf_counter() - started
    extra: dict[str, object] = {"wall_time_s": wall, **core.summary()}
    if scenario.faithful:
        extra["faithful_soe_clip_events"] = env.plant.clip_events
        extra["faithful_soe_clipped_mwh"] = env.plant.clipped_mwh
    if controller.name in SPECS:
        extra.update(describe(controller.name))
    summary = summarize(records, scenario=cfg.name, controller=controller.name,
                        accounting=cfg.accounting, interval_hours=scenario.interval_hours,
                        seed=cfg.seed,
                        cap_aud_per_mwh=scenario.cap_aud_per_mwh, extra=extra)
    return SimulationResult(scenario, controller, records, summary)


def simulate(
    config: ScenarioConfig,
    controller_name: str,
    out_dir: str | Path | None,
    *,
    progress: Callable[[Iterable[int]], Iterable[int]] | None = None,
    figures: bool = True,
    record: bool = False,
) -> SimulationResult:
    """Build the scenario, run it, and write ``intervals.csv``, ``summary.json`` and figures."""
    scenario = build_scenario(config)
    controller = controller_for(controller_name, scenario, record=record)
    result = run_simulation(scenario, controller, progress=progress)
    if out_dir is not None:
        write_outputs(out_dir, result, figures=figures)
    return result


def write_outputs(out_dir: str | Path, result: SimulationResult, *, figures: bool) -> None:
    """``intervals.csv``, ``summary.json`` and (when asked) ``figures/`` of one run: the
    same for the in-process run and the emulator service."""
    out = Path(out_dir)
    write_records(out, result.records, result.summary)
    if figures:
        from pricemaker.figures import write_figures  # matplotlib only when asked

        s = result.scenario
        write_figures(out / "figures", result.records, controller=str(result.summary["controller"]),
                      title=f"{s.config.name}, {s.config.accounting}",
                      interval_hours=s.interval_hours, steps_per_day=s.steps_per_day)
    log.info("wrote %s", out)
