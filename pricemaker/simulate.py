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

import numpy as np

from bidder.controller import Controller, MPCController
from bidder.shield import Shield
from market_emulator.env import MarketEnv
from market_emulator.scenario import Scenario, build_scenario
from pricemaker.config import ScenarioConfig
from pricemaker.outputs import IntervalRecord, summarize, write_intervals_csv, write_summary

__all__ = ["CONTROLLERS", "SimulationResult", "make_controller", "run_simulation", "simulate"]

log = logging.getLogger(__name__)

CONTROLLERS = ("mpc",)


def make_controller(name: str, scenario: Scenario, *, record: bool = False) -> Controller:
    cfg = scenario.config
    if name == "mpc":
        return MPCController(cfg.battery, scenario.energy_hours, cfg.mpc, record=record)
    raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")


@dataclass
class SimulationResult:
    scenario: Scenario
    controller: Controller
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
    env = MarketEnv(scenario)
    env.reset(seed=cfg.seed)
    shield = Shield(cfg.battery, scenario.energy_hours)
    records: list[IntervalRecord] = []
    started = time.perf_counter()
    steps: Iterable[int] = range(scenario.n_intervals)
    for _ in (progress(steps) if progress else steps):
        state = env.market_state()
        telemetry = env.telemetry()
        out = controller.decide(state, telemetry)
        decision = shield.apply(out.proposed, out.supervisor, state, telemetry)
        # Checked again, independently of the decision: a shield bug cannot hide here.
        after = shield.check(decision.bid, state, telemetry)
        outcome = env.step_bid(decision.bid)
        bid = decision.bid
        records.append(IntervalRecord(
            interval_end=np.datetime_as_string(outcome.interval_end, unit="s"),
            demand_mw=outcome.demand_mw,
            clearing_price_aud_per_mwh=outcome.clearing.price_aud_per_mwh,
            bid_price_aud_per_mwh=bid.price_aud_per_mwh if bid else float("nan"),
            bid_power_mw=bid.power_mw if bid else 0.0,
            dispatched_power_mw=outcome.clearing.battery_dispatch_mw,
            soe_mwh=outcome.soe_mwh,
            revenue_aud=outcome.revenue_aud,
            shield_fired=int(decision.fired),
            violation_before_shield=int(decision.proposed.any),
            forecast_price_aud_per_mwh=outcome.forecast_price_aud_per_mwh,
            supervisor_power_mw=out.supervisor.power_mw if out.supervisor else float("nan"),
            unserved_mw=outcome.clearing.unserved_mw,
            violation_kinds=decision.proposed.kinds,
            violation_after_shield=int(after.any),
            market_rejected=int(outcome.rejected is not None),
        ))
    wall = time.perf_counter() - started
    extra: dict[str, object] = {"wall_time_s": wall}
    if isinstance(controller, MPCController):
        extra["mpc_failures"] = controller.failures
    if scenario.faithful:
        extra["faithful_soe_clip_events"] = env.plant.clip_events
        extra["faithful_soe_clipped_mwh"] = env.plant.clipped_mwh
    summary = summarize(records, scenario=cfg.name, controller=controller.name,
                        accounting=cfg.accounting, interval_hours=scenario.interval_hours,
                        seed=cfg.seed, extra=extra)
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
    controller = make_controller(controller_name, scenario, record=record)
    result = run_simulation(scenario, controller, progress=progress)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_intervals_csv(out / "intervals.csv", result.records)
        write_summary(out / "summary.json", result.summary)
        if figures:
            from pricemaker.figures import write_figures  # matplotlib only when asked

            write_figures(out / "figures", result)
        log.info("wrote %s", out)
    return result
