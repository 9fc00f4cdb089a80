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
from bidder.shield import Shield
from market_emulator.env import MarketEnv
from market_emulator.scenario import Scenario, build_scenario
from pricemaker.config import ScenarioConfig
from pricemaker.outputs import (IntervalRecord, interval_record, summarize, write_intervals_csv,
                                write_summary)

__all__ = ["CONTROLLERS", "LEARNED_CONTROLLERS", "PAPER_CONTROLLERS", "SimulationResult", "energy_hours", "make_controller", "run_simulation", "simulate",
           "write_outputs"]

log = logging.getLogger(__name__)

CONTROLLERS = ("mpc", "supervised_ac", "mpc_pm_known", "mpc_pm_learned", "supervised_ac_pm")
"""``mpc``: the paper's price-taker MPC. ``supervised_ac``: the paper's learner.
``mpc_pm_known`` / ``mpc_pm_learned``: the price-maker-aware MPC with the emulator's
stack known, or its price response learned online (:mod:`bidder.price_maker`).
``supervised_ac_pm``: the paper's learner supervised by ``mpc_pm_learned``."""
LEARNED_CONTROLLERS = ("supervised_ac", "supervised_ac_pm")
"""The controllers with a learner (a trainer in the distributed run)."""
PAPER_CONTROLLERS = ("mpc", "supervised_ac")
"""What ``pricemaker run`` runs by default: the paper's experiment."""


def energy_hours(config: ScenarioConfig) -> float:
    """Hours of energy one interval's MW move (the interval length; 1 h under the
    ``faithful`` accounting), from the config alone: a bidder needs no market data."""
    return 1.0 if config.accounting == "faithful" else config.data.resolution_min / 60.0


def supervisor_for(name: str, cfg: ScenarioConfig):
    """The supervisor of a learned controller (None: the paper's price-taker MPC)."""
    return make_controller("mpc_pm_learned", cfg) if name == "supervised_ac_pm" else None


def make_controller(name: str, scenario: Scenario | ScenarioConfig, *,
                    record: bool = False) -> Controller:
    cfg = scenario.config if isinstance(scenario, Scenario) else scenario
    if name == "mpc":
        return MPCController(cfg.battery, energy_hours(cfg), cfg.mpc,
                             agent_id=cfg.services.agent_id, record=record)
    if name in LEARNED_CONTROLLERS:
        from bidder.learned import SupervisedACController

        return SupervisedACController(cfg.battery, energy_hours(cfg), cfg.mpc, cfg.supervised_ac,
                                      seed=cfg.seed, agent_id=cfg.services.agent_id, name=name,
                                      supervisor=supervisor_for(name, cfg))
    if name in ("mpc_pm_known", "mpc_pm_learned"):
        import numpy as np

        from bidder.price_maker import KnownCurve, LearnedCurve, PriceMakerMPCController

        if name == "mpc_pm_known":
            from market_emulator.scenario import other_offers

            price, mw = ((scenario.offer_price_aud_per_mwh, scenario.offer_mw)
                         if isinstance(scenario, Scenario) else other_offers(cfg))
            response = KnownCurve(np.asarray(price, float), np.asarray(mw, float),
                                  window_mw=max(cfg.battery.max_discharge_mw,
                                                cfg.battery.max_charge_mw))
        else:
            response = LearnedCurve()
        return PriceMakerMPCController(cfg.battery, energy_hours(cfg), cfg.mpc,
                                       agent_id=cfg.services.agent_id, record=record,
                                       response=response, name=name)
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
    env = MarketEnv(scenario, market_id=cfg.services.market_id, agent_id=cfg.services.agent_id)
    env.reset(seed=cfg.seed)
    shield = Shield(cfg.battery, scenario.energy_hours)
    core = BidderCore(controller, shield, env.agent_id)
    # The market's own check of the applied bid, independent of the bidder's shield: a
    # shield bug cannot hide here.
    audit = Shield(cfg.battery, scenario.energy_hours)
    records: list[IntervalRecord] = []
    observe = getattr(controller, "observe", None)  # a learning controller's feedback
    wants_counterfactual = getattr(controller, "wants_counterfactual", False)
    started = time.perf_counter()
    steps: Iterable[int] = range(scenario.n_intervals)
    for _ in (progress(steps) if progress else steps):
        state = env.market_state()
        telemetry = env.telemetry()
        bid = core.act(state, telemetry)
        offer = None if bid.abstain else bid
        after = audit.check(offer, state, telemetry)
        learns = observe is not None and core.last_decision is not None
        # Only the adaptive risk rule uses the supervisor's counterfactual: clear twice
        # only for it.
        counterfactual = (env.preview_revenue(core.last_output.supervisor)
                          if learns and wants_counterfactual and core.last_output is not None
                          else 0.0)
        outcome = env.step_bid(offer)
        records.append(interval_record(outcome, bid, violation_after_shield=after.any))
        if learns:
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
        write_outputs(out_dir, result, figures=figures)
    return result


def write_outputs(out_dir: str | Path, result: SimulationResult, *, figures: bool) -> None:
    """``intervals.csv``, ``summary.json`` and (when asked) ``figures/`` of one run: the
    same for the in-process run and the emulator service."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_intervals_csv(out / "intervals.csv", result.records)
    write_summary(out / "summary.json", result.summary)
    if figures:
        from pricemaker.figures import write_figures  # matplotlib only when asked

        write_figures(out / "figures", result)
    log.info("wrote %s", out)
