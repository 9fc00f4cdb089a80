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
from bidder.controller import Controller, MPCController
from bidder.registry import INFO, describe, make_controller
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
    observe = getattr(controller, "observe", None)  # a learning controller's feedback
    wants_counterfactual = getattr(controller, "wants_counterfactual", False)
    wants_shadow = getattr(controller, "wants_shadow", False)
    started = time.perf_counter()
    steps: Iterable[int] = range(scenario.n_intervals)
    for _ in (progress(steps) if progress else steps):
        state = env.market_state()
        telemetry = env.telemetry()
        bid = core.act(state, telemetry)
        offer = None if bid.abstain else bid
        after = check_bid(cfg.battery, scenario.energy_hours, offer, state, telemetry)
        learns = observe is not None and core.last_decision is not None
        # Only the adaptive risk rule uses the supervisor's counterfactual: clear twice
        # only for it.
        counterfactual = (env.preview_revenue(core.last_output.supervisor)
                          if learns and wants_counterfactual and core.last_output is not None
                          else 0.0)
        shadow = env.shadow(bid) if wants_shadow else None  # the other bid, cleared alone
        outcome = env.step_bid(offer)
        records.append(interval_record(outcome, bid, violation_after_shield=after.any))
        if learns and wants_shadow:
            observe(outcome.revenue_aud, core.last_decision,
                    dispatched_mw=outcome.clearing.battery_dispatch_mw, shadow=shadow)
        elif learns:
            observe(outcome.revenue_aud, core.last_decision, counterfactual)
    if hasattr(controller, "finish"):
        controller.finish()
    wall = time.perf_counter() - started
    extra: dict[str, object] = {"wall_time_s": wall}
    if isinstance(controller, MPCController):
        extra["mpc_failures"] = controller.failures
    if getattr(controller, "learner", None) is not None:
        extra["mpc_failures"] = controller.failures
        extra["learner"] = {
            "updates": len(controller.updates),
            "policy_version": controller.learner.version,
            "final_k": float(records[-1].k) if records else 0.0,
        }
        if hasattr(controller, "authority"):  # the residual learner's trust rule
            extra["learner"]["authority_share"] = (
                float(sum(r.k or 0.0 for r in records) / len(records)) if records else 0.0)
            extra["learner"]["evaluations"] = controller.evaluations
            extra["learner"]["advantage"] = dict(controller.advantages)
    curve = getattr(controller, "learned_curve", None)
    if curve is not None and (got := curve()) is not None:  # a learned stack
        extra["learned_stack"] = {"points": got[3], "steps": int(len(got[0]))}
    if scenario.faithful:
        extra["faithful_soe_clip_events"] = env.plant.clip_events
        extra["faithful_soe_clipped_mwh"] = env.plant.clipped_mwh
    if controller.name in INFO:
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
